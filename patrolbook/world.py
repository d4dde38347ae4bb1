"""The warehouse aisle in pymunk: shelves, walking people, and the robot on its rail.

Coordinates are SI and top-down: `x` runs along the aisle (and the rail) from 0 to
`aisle_length`, `y` across it from 0 to `aisle_width`; the shelving rows lie beyond
`y = 0` and `y = aisle_width`. The rail runs along the centre line `y = aisle_width / 2`.

numpy + pymunk only. People are dynamic bodies steered by a force toward a target inside
their crowd zone; one who reaches it stands for a while (`dwell_time`), then draws the
next. The steering is computed for all of them at once with numpy and written back with
`pymunk.batch`, so the Python cost of a physics step does not grow with a loop over bodies.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk.batch as batch

from .config import PatrolConfig

WORKER, VISITOR = 0, 1
_WALL = 0.05  # half thickness of the walls, m
_FIELDS = batch.BodyFields.POSITION | batch.BodyFields.VELOCITY
_LAYOUT = batch.get_body_layout(_FIELDS)
_P, _V = _LAYOUT[batch.BodyFields.POSITION][0], _LAYOUT[batch.BodyFields.VELOCITY][0]
_COLS = np.array([_P, _P + 1, _V, _V + 1])  # columns x, y, vx, vy of a batch record
_BUFFERS = threading.local()


def _buffers() -> tuple[batch.Buffer, batch.Buffer]:
    """This thread's (read, force) pymunk batch buffers, shared by all its Worlds.

    pymunk never frees the C arrays of a `batch.Buffer`, so making one per step, or per
    episode, leaks memory; these two are made once per thread and reused (every use
    fills and empties them at once, so Worlds never see each other's data)."""
    if not hasattr(_BUFFERS, "pair"):
        _BUFFERS.pair = (batch.Buffer(), batch.Buffer())
    return _BUFFERS.pair


@dataclass(frozen=True)
class CrowdZone:
    start: float
    """Start of the zone along the aisle, m."""
    end: float
    """End of the zone along the aisle, m."""


class World:
    """One episode's aisle. Build a new one for each episode."""

    def __init__(self, cfg: PatrolConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.space = pymunk.Space()
        self.space.collision_slop = 0.01  # metres, not pixels (pymunk's default is 0.1)
        self.space.iterations = 5
        self._add_walls()
        self.zones = draw_zones(cfg, rng)
        self.kind, self._lo, self._hi = self._draw_people()
        self.look = rng.integers(0, 1 << 16, self.n_people)  # clothes: picks a palette entry
        self.targets = self._draw_targets(np.arange(len(self.kind)))
        self.robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)  # hangs overhead: no shape
        self.robot.position = (self.x_min, self.rail_y)
        self.direction = 1.0
        self.space.add(self.robot)
        self._rows = self._people_rows()
        self._force = np.zeros((self._n_rows, 2))
        self.dwell = np.zeros(self.n_people)  # seconds each person still stands at its spot
        self.standing = np.zeros(self.n_people, bool)
        self._state = self._read()
        self.time = 0.0

    # --- construction ---------------------------------------------------------------
    @property
    def rail_y(self) -> float:
        return self.cfg.aisle_width / 2

    @property
    def x_min(self) -> float:
        """Leftmost robot position: the footprint just touches the aisle's end."""
        return self.cfg.w_fov / 2

    @property
    def x_max(self) -> float:
        return self.cfg.aisle_length - self.cfg.w_fov / 2

    def _add_walls(self) -> None:
        L, W = self.cfg.aisle_length, self.cfg.aisle_width
        body = self.space.static_body
        for a, b in [((0, -_WALL), (L, -_WALL)), ((0, W + _WALL), (L, W + _WALL)),  # shelf fronts
                     ((-_WALL, 0), (-_WALL, W)), ((L + _WALL, 0), (L + _WALL, W))]:  # aisle ends
            seg = pymunk.Segment(body, a, b, _WALL)
            seg.friction = 0.0
            self.space.add(seg)

    def _draw_people(self):
        cfg, rng = self.cfg, self.rng
        lo, hi, kind = [], [], []
        for zone in self.zones:
            n = int(rng.integers(cfg.people_per_zone[0], cfg.people_per_zone[1] + 1))
            lo += [zone.start] * n
            hi += [zone.end] * n
            # a crowd of mostly workers, some visitors
            kind += list(np.where(rng.random(n) < cfg.worker_share, WORKER, VISITOR))
        lo += [0.0] * cfg.n_wanderers
        hi += [cfg.aisle_length] * cfg.n_wanderers
        kind += [VISITOR] * cfg.n_wanderers
        lo, hi = np.array(lo, float), np.array(hi, float)
        self.people = []
        for p in _place_without_overlap(lo, hi, cfg, rng):
            body = pymunk.Body(cfg.person_mass, float("inf"))  # people slide, they do not spin
            body.position = tuple(p)
            shape = pymunk.Circle(body, cfg.person_radius)
            shape.friction, shape.elasticity = 0.0, 0.0
            self.space.add(body, shape)
            self.people.append(body)
        return np.array(kind, dtype=np.int8), lo, hi

    def _draw_targets(self, idx: np.ndarray) -> np.ndarray:
        """New walking targets for people `idx`, each inside its own zone."""
        r = self.cfg.person_radius
        x = self.rng.uniform(self._lo[idx] + r, self._hi[idx] - r)
        y = self.rng.uniform(r, self.cfg.aisle_width - r, size=len(idx))
        return np.stack([x, y], axis=1)

    # --- state ----------------------------------------------------------------------
    @property
    def n_people(self) -> int:
        return len(self.kind)

    @property
    def robot_x(self) -> float:
        return float(self.robot.position.x)

    def _people_rows(self) -> np.ndarray:
        """Row of each person in pymunk's batch records (which also list robot and walls)."""
        buf = _buffers()[0]
        buf.clear()
        batch.get_space_bodies(self.space, batch.BodyFields.BODY_ID, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp)
        self._n_rows = len(ids)
        row_of = {int(i): r for r, i in enumerate(ids)}
        return np.array([row_of[b.id] for b in self.people], dtype=np.intp)

    def _read(self) -> np.ndarray:
        """(N, 4) array of x, y, vx, vy for the people, in the order they were added."""
        buf = _buffers()[0]
        buf.clear()
        batch.get_space_bodies(self.space, _FIELDS, buf)
        rec = np.frombuffer(buf.float_buf(), dtype=np.float64)
        return rec.reshape(-1, _LAYOUT.float_stride)[self._rows][:, _COLS]

    def people_positions(self) -> np.ndarray:
        """(N, 2) positions of the people, m (read once per frame, after the physics)."""
        return self._state[:, :2]

    # --- dynamics -------------------------------------------------------------------
    def step(self, speed: float) -> None:
        """Advance one camera frame: people walk, the robot drives at `speed` m/s.

        People steer once per frame (a controller at the frame rate, 10 Hz at the defaults)
        and the physics integrates the resulting force over `physics_substeps` fixed steps;
        chipmunk clears forces after every step, so the same force is written before each of them.
        """
        forces = self._steering_forces()
        for _ in range(self.cfg.physics_substeps):
            batch.set_space_bodies(self.space, batch.BodyFields.FORCE, forces)
            self.space.step(self.cfg.dt)
        self._drive(speed / self.cfg.fps)
        self.time += 1.0 / self.cfg.fps
        self._state = self._read()

    def _steering_forces(self) -> batch.Buffer:
        p, v = self._state[:, :2], self._state[:, 2:]
        self._update_targets(p)
        self._force[self._rows] = steering_force(p, v, self.targets, self.cfg)
        out = _buffers()[1]
        out.set_float_buf(self._force.ravel())  # rows of the robot and walls stay zero
        return out

    def _update_targets(self, p: np.ndarray) -> None:
        """Walk to a spot, stand there a while (a crowd talks), then pick a new spot."""
        cfg = self.cfg
        d = self.targets - p
        arrived = np.einsum("ij,ij->i", d, d) < cfg.arrive_radius ** 2
        start = arrived & ~self.standing
        if start.any():
            self.standing[start] = True
            self.dwell[start] = self.rng.uniform(*cfg.dwell_time, int(start.sum()))
        self.dwell[self.standing] -= 1.0 / cfg.fps
        leave = self.standing & (self.dwell <= 0)
        if leave.any():
            idx = np.flatnonzero(leave)
            self.targets[idx] = self._draw_targets(idx)
            self.standing[idx] = False

    def _drive(self, distance: float) -> None:
        """Move the robot `distance` m along the rail, turning back at the ends."""
        x = self.robot.position.x + self.direction * distance
        while not (self.x_min <= x <= self.x_max):  # a reflection (loops only if w_fov ~ L)
            if x > self.x_max:
                x, self.direction = 2 * self.x_max - x, -1.0
            else:
                x, self.direction = 2 * self.x_min - x, 1.0
        self.robot.position = (x, self.rail_y)  # pinned to the rail


def steering_force(p: np.ndarray, v: np.ndarray, targets: np.ndarray,
                   cfg: PatrolConfig) -> np.ndarray:
    """F = m (v_des - v) / tau: relax each velocity toward the desired one.

    v_des points at the target with the walking speed, scaled down linearly inside
    `slow_radius` so people come to rest on their spot (Reynolds' arrive behaviour).
    All arrays are (N, 2); one numpy expression for everyone, no loop over people.
    """
    d = targets - p
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    speed = cfg.walk_speed * np.minimum(1.0, dist / cfg.slow_radius)
    v_des = d * (speed / np.maximum(dist, 1e-9))[:, None]
    return (cfg.person_mass / cfg.steer_tau) * (v_des - v)


def draw_zones(cfg: PatrolConfig, rng: np.random.Generator) -> list[CrowdZone]:
    """Crowd zones at random places, never closer than `zone_gap` to each other or an end.

    Sampling the free floor and spreading it over the gaps makes every arrangement that
    satisfies the spacing possible, with no rejection loop.
    """
    free = cfg.aisle_length - cfg.n_zones * cfg.zone_length - (cfg.n_zones + 1) * cfg.zone_gap
    shares = rng.dirichlet(np.ones(cfg.n_zones + 1)) * free
    zones, x = [], 0.0
    for k in range(cfg.n_zones):
        x += cfg.zone_gap + shares[k]
        zones.append(CrowdZone(float(x), float(x + cfg.zone_length)))
        x += cfg.zone_length
    return zones


def _place_without_overlap(lo, hi, cfg: PatrolConfig, rng: np.random.Generator) -> np.ndarray:
    """Initial positions inside each person's x-range, each drawn until it overlaps nobody
    placed before; after 200 draws the last stands and the physics pushes them apart."""
    r, W = cfg.person_radius, cfg.aisle_width
    placed = np.empty((0, 2))
    for a, b in zip(lo, hi):
        for _ in range(200):
            p = np.array([rng.uniform(a + r, b - r), rng.uniform(r, W - r)])
            if len(placed) == 0 or np.min(np.linalg.norm(placed - p, axis=1)) > 2.05 * r:
                break
        placed = np.vstack([placed, p])  # after 200 tries, overlap: the physics pushes apart
    return placed
