"""The nightly recalibration's files: ``nightly.json`` (the config) and ``history.jsonl`` (one line a run).

Relative paths in a config resolve against the folder holding the config file, so a config and its
rig can move together. See docs/nightly_localize.md.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from pixart_cli.models.base import Strict


class LiveSource(Strict):
    """Capture from a live bus for a fixed time."""

    interface: str = Field("slcan", description="python-can interface, e.g. slcan, socketcan, virtual")
    channel: str = Field(description="bus channel, e.g. /dev/ttyACM0 or slcan0")
    bitrate: int | None = Field(None, gt=0, description="bus bit rate, bit/s (null: the rig's)")
    duration_s: float = Field(gt=0, description="how long to capture, s")


class NightlySource(Strict):
    """Where the night's frames come from: exactly one of ``live`` or ``log_dir``."""

    live: LiveSource | None = Field(None, description="capture a live bus for duration_s")
    log_dir: str | None = Field(
        None, description="replay the newest log in this folder (relative: to the config's folder)")
    pattern: str = Field("*.log", description="glob the log names must match; the newest (mtime) "
                         "is replayed")

    @model_validator(mode="after")
    def _one_kind(self) -> NightlySource:
        if (self.live is None) == (self.log_dir is None):
            raise ValueError("give exactly one of live or log_dir")
        return self


class NightlyGates(Strict):
    """The tests a new calibration must pass before ``current`` moves to it."""

    max_rms_px: float = Field(1.0, gt=0, description="largest acceptable overall RMS reprojection, px")
    min_observations: int = Field(
        10, ge=0, description="fewest board observations (camera, press) each camera must have")
    drift_mm: float = Field(
        10.0, ge=0, description="a camera whose aligned position moved more than this (and "
        "significantly) is reported as moved, mm")
    drift_deg: float = Field(
        0.5, ge=0, description="a camera whose aligned orientation turned more than this (and "
        "significantly) is reported as moved, deg")
    drift_sigmas: float = Field(
        4.0, gt=0, description="significance a move must reach, in combined pose sigmas "
        "(Mahalanobis distance of the aligned change)")
    max_moved_cameras: int | None = Field(
        1, ge=0, description="reject when more cameras than this moved (the rig itself was "
        "disturbed and the alignment cannot tell which); null = never reject for moves")
    sigma_floor_mm: float = Field(
        0.5, gt=0, description="position sigma used where a result gives none (fixed camera), mm")
    sigma_floor_deg: float = Field(
        0.02, gt=0, description="rotation sigma used where a result gives none, deg")
    intrinsics_sigmas: float = Field(
        4.0, gt=0, description="an intrinsic that changed by more than this many combined sigmas "
        "of the two solves is flagged (not a rejection)")


class Retention(Strict):
    """What the store keeps (docs/nightly.md "Retention"). A null keeps everything of its kind.
    Pruning happens only after an accepted night switched ``current`` (or by ``--prune``) and never
    touches the run ``current`` points at nor the last accepted run."""

    keep_accepted: int | None = Field(
        None, ge=1, description="accepted runs kept (the newest N; older ones removed whole); null: all")
    keep_rejected: int | None = Field(
        None, ge=0, description="rejected and failed run folders kept (the newest M); null: all")
    keep_raw_days: float | None = Field(
        None, ge=0, description="the night's capture (raw.json) of a kept run is removed once the run "
        "is older than D days (calibration, report and history stay); null: forever")


NotifyEvent = Literal["rejected", "drift", "error", "stale"]
NOTIFY_EVENTS: tuple[NotifyEvent, ...] = ("rejected", "drift", "error", "stale")


class Notify(Strict):
    """A command run (through the shell) after a night with one of the ``on`` events; the run's
    summary is in ``PIXART_NIGHTLY_*`` environment variables and as JSON on stdin."""

    on: list[NotifyEvent] = Field(
        default_factory=lambda: list(NOTIFY_EVENTS),
        description="events that run the command: rejected (a gate failed), drift (a camera moved "
        "or its intrinsics changed), error (the run failed), stale (no new log)")
    command: str = Field(min_length=1, description="shell command, run in the config's folder")
    timeout_s: float = Field(60.0, gt=0, description="the command is killed after this long, s")


class NightlyConfig(Strict):
    """``nightly.json``: what ``pixart nightly`` runs each night."""

    schema_version: Literal["pixart.nightly/1"] = Field(description="format and major version")
    rig: str = Field(description="rig description file (relative: to the config's folder)")
    source: NightlySource = Field(description="{live: {interface, channel, bitrate, duration_s}} "
                                  "or {log_dir, pattern}")
    output: str = Field(description="output folder holding runs/, current and history.jsonl "
                        "(relative: to the config's folder)")
    gates: NightlyGates = Field(default_factory=NightlyGates, description="acceptance gates")
    export_formats: list[str] = Field(default_factory=list,
                                      description="export formats written for an accepted run")
    report: bool = Field(True, description="write report.html in the run folder when the report "
                         "stage is installed")
    keep_raw: bool = Field(True, description="keep the night's capture (raw.json) in the run folder; "
                           "false deletes it once filtered (a long live night is large)")
    lock_stale_after_s: float = Field(
        6 * 3600.0, gt=0, description="a lock older than this is taken over even if its pid lives, s")
    lock_wait_s: float = Field(
        0.0, ge=0, description="how long to wait for a held lock before giving up, s")
    retention: Retention = Field(default_factory=Retention,
                                 description="{keep_accepted, keep_rejected, keep_raw_days}")
    notify: Notify | None = Field(None, description="{on: [events], command}: alert command")
    expect_every_h: float = Field(
        26.0, gt=0, description="--status is unhealthy (exit 4) when no run happened within this "
        "many hours, h")

    @field_validator("export_formats")
    @classmethod
    def _unique_formats(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError("export format listed twice")
        return value


class CameraDrift(Strict):
    """How far one camera moved between the last accepted calibration and this one."""

    camera: str = Field(description="camera name")
    drift_mm: float = Field(description="position change after the rigid alignment, mm")
    drift_deg: float = Field(description="orientation change after the rigid alignment, deg")
    significance: float = Field(
        description="the larger of the position and rotation change in combined sigmas (Mahalanobis)")
    moved: bool = Field(description="significant and above the mm or deg threshold")
    in_alignment: bool = Field(True, description="used to fit the rigid alignment (false: outlier)")
    sigma_mm: float | None = Field(
        None, description="combined relative position sigma of the two solves along the shift, mm")
    sigma_deg: float | None = Field(
        None, description="combined relative rotation sigma of the two solves about the turn, deg")
    intrinsics_changed: list[str] = Field(
        default_factory=list, description="intrinsics that changed by more than "
        "gates.intrinsics_sigmas combined sigmas (both solves must give a sigma)")
    intrinsics_significance: float | None = Field(
        None, description="largest intrinsic change in combined sigmas (null: no intrinsic has a "
        "sigma in both solves, e.g. held fixed)")


class PrunedItem(Strict):
    """One thing retention removed (or, with --dry-run, would remove)."""

    run_dir: str = Field(description="run folder, relative to the output folder")
    what: Literal["run", "raw"] = Field(description="run: the whole folder; raw: its raw.json")
    bytes: int = Field(ge=0, description="disk space freed, bytes")
    why: str = Field(description="the retention rule, e.g. keep_accepted 30")


class SourceFile(Strict):
    """Identity of the log a run replayed, to tell a new night's log from one already used."""

    path: str = Field(description="the log file replayed")
    sha256: str = Field(description="SHA-256 of the file's bytes, hex")
    size: int = Field(ge=0, description="file size, bytes")
    mtime_unix: float = Field(description="modification time, s since the epoch")
    mtime_utc: str = Field(description="modification time, ISO 8601 UTC")


class HistoryLine(Strict):
    """One line of ``history.jsonl``: one nightly run."""

    schema_version: Literal["pixart.nightly-history/1"] = Field(description="format and major version")
    date: str = Field(description="start of the run, ISO 8601 UTC")
    verdict: Literal["accepted", "rejected", "failed"] = Field(
        description="accepted (current moved), rejected (a gate failed), failed (the run broke)")
    exit_code: int = Field(description="exit code of the run: 0, 4 or 1")
    rms_px: float | None = Field(None, description="overall RMS reprojection of the new solve, px")
    n_presses: int | None = Field(None, description="presses found")
    cameras: list[CameraDrift] = Field(default_factory=list, description="per camera drift")
    moved: list[str] = Field(default_factory=list, description="cameras reported as moved")
    failed_gates: list[str] = Field(default_factory=list, description="gates that failed")
    previous: str | None = Field(None, description="run folder of the calibration compared against")
    run_dir: str | None = Field(None, description="run folder, relative to the output folder (null: "
                                "a failed run that left nothing but this line)")
    source: str | None = Field(None, description="log replayed, or the live channel")
    reason: str | None = Field(None, description="why it was rejected or failed; news when accepted")
    seconds: float | None = Field(None, description="wall time of the run, s")
    stale_lock: str | None = Field(
        None, description="the lock a dead or stale earlier run left, taken over by this run")
    source_file: SourceFile | None = Field(
        None, description="sha256, size and mtime of the log replayed (null: live capture)")
    stale: bool = Field(
        False, description="failed because the newest log is the one the last accepted or rejected "
        "run used (same content) or older than it: nothing new to calibrate from")
    forced: bool = Field(False, description="run with --force: a log already used was replayed again")
    event: Literal["run", "use", "prune"] = Field(
        "run", description="run: a night; use: current set by hand (--use); prune: --prune by hand")
    disk_bytes: int | None = Field(
        None, description="disk use of the run folder when it was published, bytes (prune lines: "
        "of the whole output folder after pruning)")
    intrinsics_changed: list[str] = Field(
        default_factory=list, description="cameras with an intrinsic changed beyond its sigma")
    repaired_current: str | None = Field(
        None, description="current was not usable (outside the store, not an accepted or not a "
        "validating run) and was repaired: what it was and where it points now")
    pruned: list[PrunedItem] = Field(default_factory=list,
                                     description="what retention removed after this run")
    notify: str | None = Field(None, description="the notify command's outcome (sent / failed: why)")


ARTIFACTS = [("nightly.v1", NightlyConfig), ("nightly-history.v1", HistoryLine)]
