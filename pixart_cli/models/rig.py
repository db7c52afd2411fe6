"""The rig description, ``rig.json``: every hardware fact a stage needs."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    SerializerFunctionWrapHandler,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from pixart_cli import cameras
from pixart_cli.models.base import Strict, omit_none

TRANSFORM_LENGTHS = (3, 6, 7, 12)

AbsentRule = Literal["y1023", "xy1023", "none"]

MAX_POSITION_M = 100.0          # a pose guess further away is in millimetres (pixart validate, job)
MIN_CAMERA_DISTANCE_M = 0.01    # two pose guesses closer than this are a copy
MAX_AXIS_FROM_DOWN_DEG = 60.0   # a camera looking further from -z does not see the floor
MAX_BOARD_SPAN_M = 5.0          # a board whose LEDs span more than this is in millimetres


class CanConfig(Strict):
    """How camera points travel on the CAN bus."""

    base_id: int = Field(
        100,
        description="root CAN id: an integer, or a string read as hex (\"0x64\" or \"64\"); "
        "camera_id = (id - base) // 2",
    )
    bitrate: int = Field(1_000_000, gt=0, description="bus bit rate, bit/s")
    absent_rule: AbsentRule = Field(
        "y1023",
        description="when a point slot is empty: y1023 = y == 1023 (the original reader's rule), "
        "xy1023 = both x and y == 1023, none = never",
    )
    channel: str | None = Field(None, description="default bus channel, e.g. slcan0 or /dev/ttyACM0")

    @field_validator("base_id", mode="before")
    @classmethod
    def _parse_base_id(cls, value: object) -> object:
        if isinstance(value, str):
            text = value.strip().lower()
            text = text[2:] if text.startswith("0x") else text
            try:
                return int(text, 16)
            except ValueError:
                raise ValueError(
                    f"expected an integer or a hex string such as \"0x64\", got {value!r}"
                ) from None
        return value

    @field_validator("base_id")
    @classmethod
    def _check_base_id(cls, value: int) -> int:
        if not 0 <= value <= 0x7FF - 1:
            raise ValueError(f"expected an 11-bit CAN id (0..0x7FE), got {value:#x}")
        return value


class ImageSize(Strict):
    """Sensor resolution in pixels."""

    width: int = Field(1024, gt=0, description="image width, px")
    height: int = Field(768, gt=0, description="image height, px")


class Blink(Strict):
    """The blink schedule of one button press."""

    lead_s: float = Field(0.2, ge=0, description="delay from the press to LED 1 switching on, s")
    on_s: float = Field(0.1, gt=0, description="time each LED is on, s")
    off_s: float = Field(0.1, ge=0, description="dark time after each LED, s")

    @property
    def period_s(self) -> float:
        """Time from one LED switching on to the next one switching on."""
        return self.on_s + self.off_s


class Board(Strict):
    """The LED board: point i is LED i+1 in blink order, in the board frame, metres."""

    points_m: Annotated[list[Annotated[list[float], Field(min_length=3, max_length=3)]],
                        Field(min_length=3)] = Field(
        default_factory=lambda: [[0.0, 0.12, 0.0], [0.0, 0.0, 0.0], [0.262, 0.0, 0.0], [0.262, 0.12, 0.0]],
        description="LED positions in blink order, board frame, m",
    )
    blink: Blink = Field(default_factory=Blink, description="blink timing")
    height_m: float | None = Field(
        None, description="height of the board plane above the floor when riding flat on the robot, m"
    )
    heights_m: list[Annotated[float, Field(gt=0)]] | None = Field(
        None, min_length=1, description="board plane heights the robot can carry the board at, m "
        "(e.g. [0.45, 0.9] with a spacer; default [height_m]); `pixart plan` chooses among them")

    @model_validator(mode="after")
    def _metres(self) -> Board:
        """LED positions in millimetres (a 262 m board) are refused with the fix."""
        import math

        span = max(math.dist(p, q) for p in self.points_m for q in self.points_m)
        if span > MAX_BOARD_SPAN_M:
            raise ValueError(f"the LEDs span {span:g} m, more than {MAX_BOARD_SPAN_M:g} m: millimetres? "
                             "write metres (mm / 1000)")
        return self


MARK_TIME_TOLERANCE_S = 5.0     # a floor mark given by time names the press starting nearest, this close
MIN_MARK_SPREAD_M = 0.05        # marks closer together than this cannot fix a yaw


class FloorMark(Strict):
    """A press made with the board centre (the mean of ``board.points_m``) on a marked floor point
    ``(x_m, y_m)`` of the lab's frame. Two or more marks fix the calibration frame's x, y and yaw
    (docs/plan.md): an origin and a point on +x, say."""

    press: int | None = Field(None, ge=0, description="the press, by its index in sets.json")
    t_s: float | None = Field(None, description="or the press by time: the press whose start "
                              f"(sets.json t_start_s, Unix s) is nearest, within {MARK_TIME_TOLERANCE_S:g} s")
    x_m: float = Field(description="x of the marked point in the lab's frame, m")
    y_m: float = Field(description="y of the marked point in the lab's frame, m")
    sigma_m: float = Field(0.002, gt=0, description="how well the board centre sat on the mark, "
                           "1 sigma per horizontal axis, m")

    @model_validator(mode="after")
    def _one_press(self) -> FloorMark:
        if (self.press is None) == (self.t_s is None):
            raise ValueError("give the press of a floor mark by index (press) or by time (t_s), one of them")
        return self

    def label(self) -> str:
        """How a message names the mark: ``press 12`` or ``t_s 1734640000.5``."""
        return f"press {self.press}" if self.press is not None else f"t_s {self.t_s:.3f}"


def check_marks(marks: list[FloorMark], where: str) -> None:
    """Two or more marks, no press twice, spread enough to fix a yaw; ValueError naming ``where``."""
    if len(marks) < 2:
        raise ValueError(f"{where}: at least two floor marks are needed to fix x, y and yaw, got {len(marks)}")
    keys = [(m.press, m.t_s) for m in marks]
    for i, k in enumerate(keys):
        if k in keys[:i]:
            raise ValueError(f"{where}[{i}]: {marks[i].label()} is marked twice")
    xy = [(m.x_m, m.y_m) for m in marks]
    spread = max(((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5 for a in xy for b in xy)
    if spread < MIN_MARK_SPREAD_M:
        raise ValueError(f"{where}: the marked points are within {spread * 1000:.0f} mm of each other; "
                         f"they need at least {MIN_MARK_SPREAD_M * 1000:.0f} mm apart to fix the yaw")


class PoseGuess(Strict):
    """A rough camera pose and how rough it is."""

    value: list[float] = Field(
        description="T_ref_cam (camera frame to the rig's reference frame) in a visgeom transform "
        "format: 3 [x, y, theta], 6 [tx, ty, tz, rx, ry, rz], 7 [t, qx, qy, qz, qw] or 12 (3x4 [R|t])"
    )
    sigma_m: float | Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        0.1, description="position sigma, m: one number or one per axis (reference frame)"
    )
    sigma_rad: float | Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        0.2, description="rotation sigma, rad: one number or one per axis"
    )

    @field_validator("value")
    @classmethod
    def _check_len(cls, value: list[float]) -> list[float]:
        if len(value) not in TRANSFORM_LENGTHS:
            raise ValueError(f"expected 3, 6, 7 or 12 numbers, got {len(value)}")
        from pixart_cli.geometry import parse_transform

        parse_transform(value)  # ValueError (not a rotation, not finite, ...) names the problem
        return value

    @field_validator("sigma_m", "sigma_rad")
    @classmethod
    def _positive(cls, value: float | list[float]) -> float | list[float]:
        values = value if isinstance(value, list) else [value]
        if any(v <= 0 for v in values):
            raise ValueError("sigmas must be > 0")
        return value

    def sigma_m3(self) -> list[float]:
        return list(self.sigma_m) if isinstance(self.sigma_m, list) else [self.sigma_m] * 3

    def sigma_rad3(self) -> list[float]:
        return list(self.sigma_rad) if isinstance(self.sigma_rad, list) else [self.sigma_rad] * 3


class RigCamera(Strict):
    """One camera of the rig."""

    name: str = Field(min_length=1, description="unique camera name, e.g. cam00")
    camera_id: int = Field(ge=0, le=1023, description="global camera id on the bus")
    model: str = Field(description="camera model name from the registry (eucm, ucm, mei, pinhole, ...)")
    values: list[float] = Field(description="intrinsics in the registry's parameter order")
    values_sigma: list[float | None] | None = Field(
        None, description="optional prior sigma per intrinsic (null = no prior), e.g. from a bench calibration"
    )
    fixed: list[str] = Field(default_factory=list, description="intrinsic parameter names to hold fixed")
    pose_guess: PoseGuess | None = Field(None, description="rough pose, T_ref_cam")

    @field_validator("model")
    @classmethod
    def _known_model(cls, value: str) -> str:
        if value not in cameras.MODELS:
            raise ValueError(f"unknown camera model {value!r}, choose one of {', '.join(sorted(cameras.MODELS))}")
        return value

    @field_validator("values", "values_sigma")
    @classmethod
    def _count(cls, value: list | None, info: ValidationInfo) -> list | None:
        model = info.data.get("model")
        if value is None or model not in cameras.MODELS:
            return value
        n = cameras.MODELS[model].n_params
        if len(value) != n:
            raise ValueError(f"expected {n} numbers for {model}, got {len(value)}")
        if info.field_name == "values":
            cameras.get(model).check(value)  # bounds: ValueError names the parameter
        elif any(s is not None and not s > 0 for s in value):
            raise ValueError("prior sigmas must be > 0 (null for no prior)")
        return value

    @field_validator("fixed")
    @classmethod
    def _fixed_names(cls, value: list[str], info: ValidationInfo) -> list[str]:
        model = info.data.get("model")
        if model in cameras.MODELS:
            names = cameras.MODELS[model].params
            bad = [v for v in value if v not in names]
            if bad:
                raise ValueError(f"unknown parameter {bad[0]!r} for {model}, choose from {', '.join(names)}")
        return value


class RobotBlink(Strict):
    """How a robot's LEDs blink: one code per LED, cycled with period ``slot_s * len(code)``.

    A code is a string of ``1`` (lit) and ``0`` (dark), one character per ``slot_s``; a code of one
    character is constant (``"1"``: always on). The codes of one robot share one clock (their phase
    relative to the capture is unknown to the tracker, which finds it)."""

    slot_s: float = Field(0.05, gt=0, description="duration of one code character, s")
    codes: list[str] = Field(min_length=1, description="per LED (order of led_offsets_m): a string "
                             "of 1 (lit) and 0 (dark), one character per slot_s; \"1\" = always on")

    @field_validator("codes")
    @classmethod
    def _check_codes(cls, value: list[str]) -> list[str]:
        lengths = {len(c) for c in value if len(c) != 1}
        if len(lengths) > 1:
            raise ValueError(f"codes longer than one character must share one length, got {sorted(lengths)}")
        for i, code in enumerate(value):
            if not code or set(code) - {"0", "1"}:
                raise ValueError(f"codes[{i}]: expected a non-empty string of 0 and 1, got {code!r}")
        return value

    @property
    def cycle(self) -> int:
        """Characters per cycle (1 when every LED is constant)."""
        return max(len(c) for c in self.codes)

    def states(self) -> list[list[bool]]:
        """Per LED, its lit state for each slot of one cycle."""
        n = self.cycle
        return [[c[k % len(c)] == "1" for k in range(n)] for c in self.codes]


class Robot(Strict):
    """A robot carrying IR LEDs in a line along its +x (forward) axis, for ``pixart track``."""

    name: str = Field(min_length=1, description="unique robot name, e.g. tb1")
    led_offsets_m: Annotated[list[float], Field(min_length=2)] = Field(
        description="LED positions along the robot's +x axis from its reference point, m; unequal "
        "spacings tell the front from the back")
    height_m: float = Field(0.45, description="height of the LEDs above the floor (z of the "
                            "calibration's reference frame), m")
    blink: RobotBlink = Field(description="blink pattern (tells robots apart)")

    @model_validator(mode="after")
    def _check(self) -> Robot:
        if len(self.blink.codes) != len(self.led_offsets_m):
            raise ValueError(f"blink.codes: expected one code per LED ({len(self.led_offsets_m)}), "
                             f"got {len(self.blink.codes)}")
        offs = sorted(self.led_offsets_m)
        if min(b - a for a, b in zip(offs, offs[1:], strict=False)) < 0.01:
            raise ValueError("led_offsets_m: LEDs closer than 10 mm cannot be told apart")
        return self


class Rig(Strict):
    """``rig.json``: the hardware a capture came from."""

    schema_version: Literal["pixart.rig/1"] = Field(description="format and major version")
    name: str | None = Field(None, description="free-form rig name")
    can: CanConfig = Field(description="CAN mapping")
    image: ImageSize = Field(description="sensor resolution")
    board: Board = Field(description="calibration board")
    sample_rate_hz: float = Field(100.0, gt=0, description="each sensor's nominal sample rate, Hz")
    cameras: list[RigCamera] = Field(min_length=1, description="cameras of the rig")
    robots: list[Robot] | None = Field(None, description="robots carrying LEDs, for pixart track")
    floor_marks: list[FloorMark] | None = Field(
        None, description="presses made with the board centre on marked floor points (two or more): "
        "they fix the calibration frame's x, y and yaw (`pixart job --mark` gives them instead)")

    @model_validator(mode="after")
    def _unique(self) -> Rig:
        names = [r.name for r in self.robots or []]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"robots[{i}].name: duplicate robot name {name!r}")
        seen_names: set[str] = set()
        seen_ids: set[int] = set()
        for i, cam in enumerate(self.cameras):
            last_id = self.can.base_id + 2 * cam.camera_id + 1
            if last_id > 0x7FF:
                raise ValueError(
                    f"cameras[{i}].camera_id: camera {cam.camera_id} would use CAN id {last_id:#x} "
                    f"with base_id {self.can.base_id:#x}, beyond the 11-bit range (0x7ff)")
            if cam.name in seen_names:
                raise ValueError(f"cameras[{i}].name: duplicate camera name {cam.name!r}")
            if cam.camera_id in seen_ids:
                raise ValueError(f"cameras[{i}].camera_id: duplicate camera id {cam.camera_id}")
            seen_names.add(cam.name)
            seen_ids.add(cam.camera_id)
        if self.floor_marks is not None:
            check_marks(self.floor_marks, "floor_marks")
        return self

    @model_serializer(mode="wrap")
    def _drop_absent_robots(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """A rig without robots or floor marks is written as before (no such key), so files stay unchanged."""
        return omit_none(handler(self), "robots", "floor_marks")

    def pose_guess_problems(self) -> tuple[list[str], list[str]]:
        """(errors, warnings) about the pose guesses, one line each with the fix: rotation vectors
        with norm > 2 pi (degrees), positions duplicated or beyond 100 m (millimetres), and
        cameras whose optical axis is more than 60 deg from -z of the reference (not looking at
        the floor: an inverted T_cam_ref, or a wrong rotation)."""
        import math

        from pixart_cli.geometry import parse_transform

        errors: list[str] = []
        warnings: list[str] = []
        pos: list[tuple[str, list[float], list[float]]] = []
        for i, cam in enumerate(self.cameras):
            g = cam.pose_guess
            if g is None:
                continue
            where = f"cameras[{i}].pose_guess.value ({cam.name})"
            if len(g.value) == 6:
                norm = math.sqrt(sum(x * x for x in g.value[3:]))
                if norm > 2 * math.pi:
                    errors.append(f"{where}: rotation vector {g.value[3:]} has norm {norm:.1f} > 2 pi: "
                                  "it looks like degrees; write radians (degrees * pi / 180)")
                    continue
            T = parse_transform(g.value, z=0.0)
            t = [float(x) for x in T[:3, 3]]
            if max(abs(x) for x in t) > MAX_POSITION_M:
                errors.append(f"{where}: position {t} m is more than {MAX_POSITION_M:g} m away: "
                              "millimetres? write metres")
                continue
            rot = [float(x) for x in T[:3, :3].ravel()]
            for other, p, orot in pos:
                if math.dist(p, t) < MIN_CAMERA_DISTANCE_M:
                    copy = "a copied pose guess? give each camera its own position"
                    if any(abs(a - b) > 1e-3 for a, b in zip(rot, orot, strict=True)):
                        # the same position with another rotation: the inverses of cameras placed
                        # symmetrically about the origin coincide (-R^T t)
                        copy = ("T_cam_ref written instead of T_ref_cam (invert every pose guess)? "
                                "or " + copy)
                    errors.append(f"{where}: same position as {other} ({[round(x, 3) for x in t]} m): {copy}")
            pos.append((cam.name, t, [float(x) for x in T[:3, :3].ravel()]))
            axis = [float(x) for x in T[:3, 2]]   # the optical axis (camera z) in the reference
            ang = math.degrees(math.acos(max(-1.0, min(1.0, -axis[2]))))
            if ang > MAX_AXIS_FROM_DOWN_DEG:
                warnings.append(f"{where}: the camera looks {ang:.0f} deg away from straight down "
                                f"(-z of the reference; axis {[round(x, 3) for x in axis]}), not at "
                                "the floor: is it T_cam_ref instead of T_ref_cam (invert it), or a "
                                "wrong rotation? a camera looking down has R[:, 2] near [0, 0, -1]")
        return errors, warnings

    def check_plausible(self, name: str) -> None:
        """Raise InvalidInput (exit 3) on the first pose-guess error; log the warnings."""
        import logging

        from pixart_cli.errors import InvalidInput

        errors, warnings = self.pose_guess_problems()
        for w in warnings:
            logging.getLogger(__name__).warning("%s: %s", name, w)
        if errors:
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            raise InvalidInput(f"{name}: {errors[0]}{more}")

    def camera_by_id(self) -> dict[int, RigCamera]:
        return {c.camera_id: c for c in self.cameras}

    def can_id_range(self) -> tuple[int, int]:
        """Inclusive range of CAN ids this rig's cameras use."""
        ids = [c.camera_id for c in self.cameras]
        return self.can.base_id + 2 * min(ids), self.can.base_id + 2 * max(ids) + 1


ARTIFACTS = [("rig.v1", Rig)]
