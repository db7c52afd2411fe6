"""The cyclic garbage collector's policy while a command of the CLI runs (issue 13).

Python's default collects the young generation after every 700 net new containers and about every
100th time the whole heap: parsing a job or a capture and building a result's ~13,000 residual rows
allocate ~10^5-10^6 lists and dicts that reference counting frees anyway, while each collection
walks what is young and each full one every object of numpy, pydantic and the job. The commands make
few reference cycles (~1,200 cyclic garbage objects found in a whole 16-camera solve, ~1,000 in
filtering an hour of a 16-camera capture, ~750 in a minute of live capture at 8,000 frames/s, most
of them while importing; a nightly run on the sample ~70,000), so the young generation is collected
after 50,000 net new containers instead; the older generations keep their ratios (10, 10). Cyclic
garbage is still collected, and what it can hold is bounded by about one young generation
(tests/test_startup.py). Measured with Python's default -> this policy (one run each, CPU s, peak
RSS): live capture from an slcan adaptor for 60 s 8.2 -> 7.8 s, 57 -> 58 MB; replay of an hour's log
88 MB both; filter of that hour 25.8 -> 25.2 s (GC 0.71 -> 0.04 s), 146 MB both; track replay of 15
minutes with 3 robots 78.2 -> 76.2 s (GC 3.5 -> 0.85 s), 126 MB both; nightly on the sample 3.3 ->
2.8 s, 151 -> 148 MB. At exit everything still alive is frozen (gc.freeze) before the interpreter's
teardown, whose collections would walk the whole heap once more (~45 ms of CPU once numpy, pydantic
and the solver are imported) only for the process to drop it; atexit handlers and the flush of the
standard streams run as before. Whole commands before -> after this policy and the plugin loader's
stand-in (pixart_cli.cli), CPU s (user + sys), medians of 9 interleaved runs on 2 shared cores:
16-camera 2,000-press solve 1.58 -> 1.47, the sample solve 0.57 -> 0.47, filter of 10 minutes of a
16-camera capture 2.53 -> 2.42, validate of a rig 0.32 -> 0.27, --help 0.084 -> 0.075.

The heap is settled when a command first opens an input (:func:`settle`, from
:func:`pixart_cli.formats.source.open_source`): by then the command has imported what it runs
(numpy, pydantic, its stage: ~45,000 functions, tuples and dicts), which lives until the process
ends, and it is frozen (gc.freeze) so that no collection walks it again. Without that every command
paid one young collection of those objects soon after (the first 50,000 containers it made, most of
them imports): 11-34 ms of CPU in each of the sample's filter, merge, job, solve, localize and
validate (medians of 5 interleaved runs, measured by gc callbacks), none after; the hour's solve 12
-> 6 ms of collections, the 2,000-press job's 25 -> 8 ms. A process that runs commands in-process
(the tests) gets those objects back in the oldest generation when the command ends (gc.unfreeze);
when something was frozen before the command started, or outside the policy, nothing is frozen.
"""

from __future__ import annotations

import atexit
import contextlib
import gc
from collections.abc import Iterator

GC_THRESHOLD = (50_000, 10, 10)
_exit_freeze_registered = False
# The state of the command running under the policy (one at a time per process: it is the process's):
_can_settle = False   # nothing was frozen when it began, and it has not settled yet
_settled = False      # it froze the heap (settle)


@contextlib.contextmanager
def gc_policy() -> Iterator[None]:
    """The collector's policy while the CLI runs (see :data:`GC_THRESHOLD`), the heap settled at
    the command's first input (:func:`settle`) and frozen at the process's exit; the caller's
    thresholds are restored afterwards (a test invoking commands in-process keeps its own), and
    what :func:`settle` froze is unfrozen. When something was frozen before (a host that froze its
    heap before forking workers, say) the command does not settle: its freeze could not be undone
    without unfreezing the host's too, and what it froze would stay frozen for good."""
    global _exit_freeze_registered, _can_settle, _settled
    old = gc.get_threshold()
    outer = (_can_settle, _settled)
    gc.set_threshold(*GC_THRESHOLD)
    if not _exit_freeze_registered:
        atexit.register(gc.freeze)
        _exit_freeze_registered = True
    _can_settle, _settled = not outer[1] and gc.get_freeze_count() == 0, outer[1]
    try:
        yield
    finally:
        if _settled and not outer[1]:
            gc.unfreeze()
        _can_settle, _settled = outer
        gc.set_threshold(*old)


def settle() -> None:
    """Freeze everything alive now, once per command run under :func:`gc_policy` when nothing was
    frozen before it (else a no-op, as outside the policy): called when the command opens its first
    input."""
    global _can_settle, _settled
    if _can_settle:
        _can_settle, _settled = False, True
        gc.freeze()
