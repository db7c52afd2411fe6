"""Each command's fixed cost (issue 13): what a command imports, and the garbage collector's policy.

No timings here (the machine is shared and noisy); the figures are in pixart_cli/cli.py's and
pixart_cli/heap.py's comments.
The subprocesses run ``cli()`` the way the ``pixart`` console script does.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import types
from pathlib import Path

import click
import pytest

from pixart_cli import cli as cli_module
from pixart_cli import heap, io
from pixart_cli.errors import EXIT_INVALID_INPUT, InvalidInput
from pixart_cli.heap import GC_THRESHOLD
from tests.conftest import ROOT, SAMPLES, run_cli

# The console script, plus a report of the modules imported (and the collector's frozen
# count at exit, after every atexit handler registered later than this one, such as the CLI's own).
RUN = (
    "import atexit, gc, sys\n"
    "def report():\n"
    "    print('MODULES=' + ','.join(sorted(sys.modules)), file=sys.stderr)\n"
    "    print(f'FROZEN={gc.get_freeze_count()}', file=sys.stderr)\n"
    "atexit.register(report)\n"
    "from pixart_cli.cli import cli\n"
    "sys.argv = ['pixart'] + sys.argv[1:]\n"
    "sys.exit(cli())\n"
)


def run_pixart(args: list[str], env: dict[str, str] | None = None) -> tuple[set[str], int, str]:
    """Run ``pixart ARGS`` in a fresh interpreter: (names of the modules in sys.modules at exit,
    objects frozen at exit, stdout)."""
    out = subprocess.run([sys.executable, "-c", RUN, *args], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, **(env or {})}, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = dict(line.split("=", 1) for line in out.stderr.splitlines() if "=" in line)
    return set(lines["MODULES"].split(",")), int(lines["FROZEN"]), out.stdout


def test_help_imports_neither_numpy_nor_pydantic() -> None:
    """``pixart --help`` lists every command without importing what the commands compute with."""
    mods, _, stdout = run_pixart(["--help"])
    assert "solve" in stdout and "validate" in stdout
    assert not mods & {"numpy", "pydantic", "pydantic_core", "orjson", "scipy", "cv2", "can",
                       "matplotlib"}, sorted(mods)


def test_solve_of_the_sample_imports_only_what_it_uses(tmp_path: Path) -> None:
    """The sample job (ir_data blocks, no images) needs numpy, pydantic and orjson, not OpenCV,
    scipy, matplotlib or python-can; and pydantic's plugin loader (importlib.metadata, email) is
    not imported when plugins are off (the CLI's default)."""
    mods, _, _ = run_pixart(["solve", str(SAMPLES / "out" / "job.json"), "-o", str(tmp_path / "r.json"),
                             "-q"])
    assert {"numpy", "pydantic", "orjson"} <= mods
    assert not mods & {"cv2", "scipy", "matplotlib", "can", "email", "importlib.metadata"}, sorted(mods)
    assert (tmp_path / "r.json").stat().st_size > 0


def test_plugins_allowed_keep_pydantic_loader() -> None:
    """PYDANTIC_DISABLE_PLUGINS set to anything but ``__all__`` (empty: plugins allowed) keeps
    pydantic's own loader, which reads the installed distributions' entry points."""
    mods, _, _ = run_pixart(["validate", str(SAMPLES / "rig.json")],
                            env={"PYDANTIC_DISABLE_PLUGINS": ""})
    assert "importlib.metadata" in mods


def test_the_loader_stand_in_answers_as_pydantic_would() -> None:
    """Under PYDANTIC_DISABLE_PLUGINS=__all__ pydantic's real loader returns no plugins: the stand-in
    the CLI puts in its place answers the same, and pydantic still builds and runs validators."""
    code = (
        "import os\n"
        "os.environ['PYDANTIC_DISABLE_PLUGINS'] = '__all__'\n"
        "from pydantic.plugin._loader import get_plugins\n"
        "print('REAL=' + repr(list(get_plugins())))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "REAL=[]" in out.stdout
    loader = sys.modules["pydantic.plugin._loader"]
    assert list(loader.get_plugins()) == []
    from pixart_cli.models.base import InputFile

    assert InputFile.model_validate({"path": "x"}).model_dump() == {"path": "x", "sha256": None}


def test_the_loader_stand_in_hands_anything_else_to_the_real_one() -> None:
    code = (
        "import sys\n"
        "import pixart_cli.cli\n"
        "assert 'importlib.metadata' not in sys.modules\n"
        "from pydantic.plugin._loader import PYDANTIC_ENTRY_POINT_GROUP\n"
        "loader = sys.modules['pydantic.plugin._loader']\n"
        "print(PYDANTIC_ENTRY_POINT_GROUP, loader.__file__ is not None, list(loader.get_plugins()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYDANTIC_DISABLE_PLUGINS": "__all__"})
    assert out.stdout.split() == ["pydantic", "True", "[]"], out


def test_frozen_at_exit_not_before() -> None:
    """The heap is frozen once the CLI has run, before the interpreter's teardown (whose
    collections would walk it again); a process that only imports the CLI freezes nothing."""
    _, frozen, _ = run_pixart(["validate", str(SAMPLES / "rig.json")])
    assert frozen > 1000
    code = ("import atexit, gc\n"
            "atexit.register(lambda: print(f'FROZEN={gc.get_freeze_count()}'))\n"
            "import pixart_cli.cli\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "FROZEN=0" in out.stdout, out.stdout


@pytest.fixture
def probe(monkeypatch: pytest.MonkeyPatch) -> dict[str, object]:
    """A ``pixart gcprobe [--fail]`` command that records the collector's settings while it runs
    (and with ``--fail`` then fails as invalid input)."""
    seen: dict[str, object] = {}

    @click.command("gcprobe")
    @click.option("--fail", is_flag=True)
    def command(fail: bool) -> None:
        seen["threshold"] = gc.get_threshold()
        seen["enabled"] = gc.isenabled()
        if fail:
            raise InvalidInput("probe: failing on purpose")

    module = types.ModuleType("pixart_cli.commands._gcprobe")
    module.command = command  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli_module.COMMANDS, "gcprobe", "_gcprobe")
    return seen


@pytest.mark.parametrize("fail", [False, True])
def test_policy_in_effect_inside_a_command_and_restored(probe: dict[str, object], fail: bool) -> None:
    before = gc.get_threshold()
    assert before != GC_THRESHOLD
    result = run_cli(["gcprobe", *(["--fail"] if fail else [])], expect=EXIT_INVALID_INPUT if fail else 0)
    assert probe["threshold"] == GC_THRESHOLD and probe["enabled"] is True
    assert gc.get_threshold() == before
    if fail:
        assert "failing on purpose" in result.output


def _cycle(i: int) -> None:
    """Make one piece of cyclic garbage: an exception kept in a local of the frame its traceback
    holds (frame -> exception -> traceback -> frame), with 100 kB attached every 200th time."""
    try:
        raise ValueError(bytearray(100_000) if i % 200 == 0 else None)
    except ValueError as exc:
        kept = exc  # noqa: F841 - the cycle


def test_memory_held_by_cycles_stays_bounded_under_the_policy() -> None:
    """What a long-running command's reference cycles can hold is bounded by the young
    generation's threshold: 60,000 cycles (55 MB if never collected; 0.3 MB held at most under
    Python's default thresholds, 46 MB with a young generation of 200,000) never hold more than
    about one young generation's worth of them (~12 MB), and collections keep finding them."""
    import tracemalloc

    old = gc.get_threshold()
    gc.collect()
    tracemalloc.start()
    try:
        gc.set_threshold(*GC_THRESHOLD)
        base = tracemalloc.get_traced_memory()[0]
        growth = []
        for i in range(60_000):
            _cycle(i)
            if i % 500 == 0:
                growth.append(tracemalloc.get_traced_memory()[0] - base)
    finally:
        gc.set_threshold(*old)
        tracemalloc.stop()
    assert max(growth) < 20_000_000, max(growth)
    assert min(growth[len(growth) // 2:]) < max(growth) / 2     # collected, not just growing slowly


@pytest.fixture
def reader(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """A ``pixart gcreader FILE`` command that reads FILE twice through pixart_cli.io and records
    the collector's frozen count before, after the first and after the second read."""
    seen: dict[str, int] = {}

    @click.command("gcreader")
    @click.argument("path")
    def command(path: str) -> None:
        seen["before"] = gc.get_freeze_count()
        io.read_json(path)
        seen["first"] = gc.get_freeze_count()
        [object() for _ in range(10)], [[] for _ in range(1000)]   # new objects: young, not frozen
        keep = [[] for _ in range(1000)]
        io.read_json(path)
        seen["second"] = gc.get_freeze_count()
        del keep

    module = types.ModuleType("pixart_cli.commands._gcreader")
    module.command = command  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli_module.COMMANDS, "gcreader", "_gcreader")
    return seen


def test_a_commands_first_input_freezes_its_heap_once_and_in_process_gets_it_back(
        reader: dict[str, int]) -> None:
    """Under the policy the first input opened freezes what is alive (the imports), a second one
    nothing more; the command's end unfreezes it for a process that runs commands in-process."""
    gc.collect()
    if gc.get_freeze_count():
        pytest.skip("something in this process froze objects before: the command keeps them frozen")
    run_cli(["gcreader", str(SAMPLES / "rig.json")])
    assert reader["before"] == 0
    assert reader["first"] > 1000          # the test process's modules and objects
    assert reader["second"] == reader["first"]
    assert gc.get_freeze_count() == 0


def test_a_command_in_a_process_that_froze_its_heap_freezes_nothing(reader: dict[str, int]) -> None:
    """A host that froze its heap before (as before forking workers): its freeze is not the
    command's to undo, so the command does not settle; repeated commands leave the frozen count
    where the host put it (were they to freeze, what they froze would stay frozen for good)."""
    gc.collect()
    if gc.get_freeze_count():
        pytest.skip("something in this process froze objects before")
    gc.freeze()
    try:
        host = gc.get_freeze_count()
        for _ in range(2):   # without a freeze the frozen count only shrinks (objects freed)
            run_cli(["gcreader", str(SAMPLES / "rig.json")])
            assert host >= reader["before"] >= reader["first"] >= reader["second"] > host - 1000
        assert host >= gc.get_freeze_count() > host - 1000
    finally:
        gc.unfreeze()


def test_inputs_read_outside_the_policy_freeze_nothing() -> None:
    before = gc.get_freeze_count()
    io.read_json(SAMPLES / "rig.json")
    heap.settle()
    assert gc.get_freeze_count() == before


# The console script with a record of every collection under the CLI's policy (its young threshold).
COLLECTIONS = (
    "import gc, sys\n"
    "from pixart_cli.heap import GC_THRESHOLD\n"
    "young = []\n"
    "def seen(phase, info):\n"
    "    if phase == 'start' and gc.get_threshold() == GC_THRESHOLD:\n"
    "        young.append(len(gc.get_objects(generation=0)))\n"
    "gc.callbacks.append(seen)\n"
    "from pixart_cli.cli import cli\n"
    "sys.argv = ['pixart'] + sys.argv[1:]\n"
    "try:\n"
    "    cli()\n"
    "finally:\n"
    "    print(f'COLLECTIONS={young}', file=sys.stderr)\n"
)


@pytest.mark.parametrize("args", [["job", "--rig", "rig.json", "out/sets.json", "-o", "{tmp}/job.json"],
                                  ["solve", "out/job.json", "-o", "{tmp}/r.json"]])
def test_short_commands_walk_no_imports(tmp_path: Path, args: list[str]) -> None:
    """The sample's job and solve make no collection under the policy: once their input is opened,
    what they imported is frozen, and what they make after stays far below the young generation's
    50,000 (6,000-9,000 containers at most). Without that each made one young collection of
    ~45,000 objects, nearly all of them imports (11-34 ms of CPU)."""
    argv = [a.format(tmp=tmp_path) if "{" in a else (str(SAMPLES / a) if a.endswith(".json") else a)
            for a in args]
    out = subprocess.run([sys.executable, "-c", COLLECTIONS, "-q", *argv], capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "COLLECTIONS=[]" in out.stderr, out.stderr
