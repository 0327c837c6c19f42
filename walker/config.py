"""The walker's configuration: player physics, the blind policy, pruning and the dataset job.

All are frozen dataclasses validated at construction (unknown keys are errors, via
:func:`worldgen.config.from_dict`). Physics constants follow Minecraft Java Edition, where one game tick is
1/20 s and distances are blocks; see docs/walker.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any

from worldgen.config import ConfigError, RenderConfig, WorldConfig, check, finite, from_dict, to_dict
from worldgen.pose import EYE_HEIGHT, PITCH_RANGE

COMPRESSIONS = ("gzip", "none")  # how frames are stored in a shard (h5py's gzip filter, or raw)


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Minecraft-like player physics, per tick (velocities in blocks/tick).

    Horizontal motion is ``v <- v * friction + accel * wish``, so the terminal walking speed is
    ``accel / (1 - friction)``: 0.098 / 0.454 = 0.2159 blocks/tick = 4.317 blocks/s on the ground, Minecraft's
    walking speed. Vertical motion is ``v <- (v - gravity) * drag``; a jump sets v = 0.42, which peaks 1.25
    blocks up. In water everything is slowed: the player sinks, and holding jump swims up.
    """

    tick_s: float = 0.05
    width: float = 0.6
    height: float = 1.8
    eye_height: float = EYE_HEIGHT  # worldgen.pose is the single source of the camera height
    gravity: float = 0.08
    air_drag: float = 0.98
    jump_velocity: float = 0.42
    ground_friction: float = 0.546
    ground_accel: float = 0.098
    air_friction: float = 0.91
    air_accel: float = 0.02
    water_friction: float = 0.8
    water_accel: float = 0.02
    water_gravity: float = 0.02
    water_drag: float = 0.8
    swim_up: float = 0.04
    water_exit_velocity: float = 0.3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            finite(f.name, getattr(self, f.name))
        check(self.tick_s > 0 and self.width > 0 and self.height > 0, "tick_s, width and height must be > 0")
        check(0 < self.eye_height <= self.height, "eye_height must lie within the player's height")
        for name in ("air_drag", "ground_friction", "air_friction", "water_friction", "water_drag"):
            check(0 <= getattr(self, name) < 1, f"{name} must be in [0, 1)")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The paper's blind random-walk policy (appendix A), with its knobs made explicit.

    Each of the ``frames`` steps: turn by a small random angle (normal, ``small_turn_deg`` std), with
    probability ``big_turn_prob`` by a big one (uniform magnitude in ``big_turn_deg``, random side); walk
    forward ``walk_ticks`` ticks; if the player moved less than ``stuck_distance`` blocks, either jump and
    walk forward again (probability ``stuck_jump_prob``) or make a big turn and walk; then record a frame.
    Pitch is a random walk (normal steps, ``pitch_step_deg`` std) reflected into ``pitch_range``.
    The start is uniform within ``spawn_radius`` of the origin; up to ``spawn_tries`` positions are drawn and
    the first on dry land is kept (Minecraft also spawns its players on land). In water the player holds
    jump (swims up) during a step with probability ``swim_prob``; otherwise it
    sinks, which is how underwater frames arise, as in the paper.
    """

    frames: int = 100
    walk_ticks: int = 6
    small_turn_deg: float = 15.0
    big_turn_prob: float = 0.1
    big_turn_deg: tuple[float, float] = (60.0, 180.0)
    stuck_distance: float = 0.2
    stuck_jump_prob: float = 0.6
    swim_prob: float = 0.85
    pitch_step_deg: float = 4.0
    pitch_range: tuple[float, float] = PITCH_RANGE
    pitch_start: tuple[float, float] = (-10.0, 15.0)
    spawn_radius: float = 256.0
    spawn_tries: int = 10
    spawn_drop: float = 3.0
    settle_ticks: int = 200

    def __post_init__(self) -> None:
        object.__setattr__(self, "big_turn_deg", tuple(float(v) for v in self.big_turn_deg))
        object.__setattr__(self, "pitch_range", tuple(float(v) for v in self.pitch_range))
        object.__setattr__(self, "pitch_start", tuple(float(v) for v in self.pitch_start))
        check(isinstance(self.frames, int) and self.frames >= 2, f"frames must be an integer >= 2, got {self.frames!r}",
              "frames")
        check(isinstance(self.walk_ticks, int) and self.walk_ticks >= 1, "walk_ticks must be an integer >= 1")
        check(isinstance(self.spawn_tries, int) and self.spawn_tries >= 1, "spawn_tries must be an integer >= 1")
        for name in ("big_turn_prob", "stuck_jump_prob", "swim_prob"):
            check(0 <= getattr(self, name) <= 1, f"{name} must be in [0, 1]")
        lo, hi = self.pitch_range
        check(-90 <= lo < hi <= 90, f"pitch_range must satisfy -90 <= lo < hi <= 90, got {self.pitch_range}")
        check(lo <= self.pitch_start[0] <= self.pitch_start[1] <= hi, "pitch_start must lie inside pitch_range")
        check(self.big_turn_deg[0] <= self.big_turn_deg[1], "big_turn_deg must be (low, high)")
        for name in ("small_turn_deg", "stuck_distance", "pitch_step_deg", "spawn_radius", "spawn_drop"):
            finite(name, getattr(self, name))
            check(getattr(self, name) >= 0, f"{name} must be >= 0")


@dataclasses.dataclass(frozen=True)
class PruneConfig:
    """When a recorded walk is rejected (the paper prunes walks that barely move or all look the same).

    ``min_displacement``: the largest horizontal distance from the first position must reach this many
    blocks. ``min_land_fraction``: on average over the probe frames, at least this fraction of the pixels
    must show land (anything but water and sky, closer than the fog's end), which rejects open-ocean walks
    whose frames all show the same water and sky. ``min_image_std``: the mean over pixels of the standard
    deviation across frames of 16x16 grey
    thumbnails (0-255 scale) must reach this, which rejects an open-ocean walk or one stuck in a hole.
    ``max_attempts`` walks are tried per scene before the generator gives up with an error.
    """

    min_displacement: float = 8.0
    min_land_fraction: float = 0.1
    min_image_std: float = 12.0
    probe_frames: int = 10
    max_attempts: int = 50

    def __post_init__(self) -> None:
        finite("min_displacement", self.min_displacement)
        finite("min_image_std", self.min_image_std)
        finite("min_land_fraction", self.min_land_fraction)
        check(0 <= self.min_land_fraction <= 1, "min_land_fraction must be in [0, 1]")
        check(self.min_displacement >= 0 and self.min_image_std >= 0, "prune thresholds must be >= 0")
        check(isinstance(self.probe_frames, int) and self.probe_frames >= 2, "probe_frames must be an integer >= 2")
        check(isinstance(self.max_attempts, int) and self.max_attempts >= 1, "max_attempts must be an integer >= 1")


@dataclasses.dataclass(frozen=True)
class GenConfig:
    """Everything that determines a dataset's bytes (workers and backend do not)."""

    scenes: int = 6000
    seed: int = 0
    size: int = 128
    test_fraction: float = 1 / 6
    shard_size: int = 100
    position_scale: float = 20.0
    compression: str = "gzip"
    compression_level: int = 4
    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)
    physics: PhysicsConfig = dataclasses.field(default_factory=PhysicsConfig)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    prune: PruneConfig = dataclasses.field(default_factory=PruneConfig)

    def __post_init__(self) -> None:
        check(isinstance(self.scenes, int) and not isinstance(self.scenes, bool) and self.scenes > 0,
              f"scenes must be a positive integer, got {self.scenes!r}", "scenes")
        check(isinstance(self.seed, int) and 0 <= self.seed < 2**63,
              f"seed must be an integer in [0, 2^63), got {self.seed!r}", "seed")
        check(isinstance(self.size, int) and 8 <= self.size <= 1024,
              f"size must be an integer in [8, 1024], got {self.size!r}", "size")
        finite("test_fraction", self.test_fraction)
        check(0 <= self.test_fraction < 1, f"test_fraction must be in [0, 1), got {self.test_fraction!r}",
              "test_fraction")
        check(isinstance(self.shard_size, int) and self.shard_size > 0,
              f"shard_size must be a positive integer, got {self.shard_size!r}", "shard_size")
        finite("position_scale", self.position_scale)
        check(self.position_scale > 0, "position_scale must be > 0", "position_scale")
        check(self.compression in COMPRESSIONS,
              f"compression must be one of {', '.join(COMPRESSIONS)}, got {self.compression!r}",
              "compression")
        check(isinstance(self.compression_level, int) and 0 <= self.compression_level <= 9,
              "compression_level must be in 0..9", "compression_level")
        render = self.render
        if isinstance(render, dict) and "size" in render and render["size"] != self.size:
            raise ConfigError(f"render.size ({render['size']!r}) differs from size ({self.size!r}): the image size "
                              "is set once, by size (--size)", key="render.size")
        for name, cls in (("world", WorldConfig), ("render", RenderConfig), ("physics", PhysicsConfig),
                          ("policy", PolicyConfig), ("prune", PruneConfig)):
            v = getattr(self, name)
            if isinstance(v, dict):
                if name == "render":
                    v = {**v, "size": self.size}
                try:
                    object.__setattr__(self, name, from_dict(cls, v))
                except ConfigError as e:
                    sub = getattr(e, "key", None)
                    raise ConfigError(f"{name}: {e}", key=f"{name}.{sub}" if sub else name) from None
            elif not isinstance(v, cls):
                raise ConfigError(f"{name} must be a mapping (a JSON object) of {cls.__name__} fields, got {v!r}",
                                  key=name)
        if self.render.size == RenderConfig().size and self.size != self.render.size:  # render's size left unset
            object.__setattr__(self, "render", dataclasses.replace(self.render, size=self.size))
        if self.render.size != self.size:
            raise ConfigError(f"render.size ({self.render.size}) differs from size ({self.size}): the image size is "
                              "set once, by size (--size)", key="render.size")

    @property
    def frames(self) -> int:
        return self.policy.frames

    @property
    def n_test(self) -> int:
        """Held-out scenes: the last ``round(scenes * test_fraction)`` scene indices."""
        return int(round(self.scenes * self.test_fraction))

    @property
    def n_train(self) -> int:
        return self.scenes - self.n_test

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GenConfig:
        d = dict(data)
        for k in ("big_turn_deg", "pitch_range", "pitch_start"):
            if isinstance(d.get("policy"), dict) and k in d["policy"]:
                d["policy"] = {**d["policy"], k: tuple(d["policy"][k])}
        return from_dict(cls, d)


HIDDEN_PREFIX = "hidden:"
"""A hidden seed's record in a manifest or shard: this prefix and a commitment to the seed (:func:`recorded`)."""


def seed_commitment(seed: int) -> str:
    """A sha256 that tells two seeds apart without revealing either (for a seed drawn from 2^63 values, as
    ``mcloc-gen --seed-file`` draws one; a small hand-picked seed could be found by trying them all)."""
    return hashlib.sha256(b"mcloc-seed\0" + str(int(seed)).encode()).hexdigest()


def recorded(cfg: GenConfig, hide_seed: bool = False) -> dict[str, Any]:
    """The config as a dataset records it (manifest, shards, work folder): :meth:`GenConfig.to_dict`, with the
    seed replaced by its commitment when it is hidden (a maintainer's hidden test split)."""
    d = cfg.to_dict()
    if hide_seed:
        d["seed"] = HIDDEN_PREFIX + seed_commitment(cfg.seed)
    return d


def from_record(d: dict[str, Any]) -> GenConfig:
    """The config of a recorded dataset; a hidden seed reads as 0 (a reader needs the scenes' own seeds, which the
    shards hold, never the master seed)."""
    if isinstance(d.get("seed"), str) and d["seed"].startswith(HIDDEN_PREFIX):
        d = {**d, "seed": 0}
    return GenConfig.from_dict(d)


def seed_is_hidden(d: dict[str, Any]) -> bool:
    return isinstance(d.get("seed"), str) and d["seed"].startswith(HIDDEN_PREFIX)
