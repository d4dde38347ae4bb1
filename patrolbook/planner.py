"""The hindsight-optimal patrol under bounded acceleration (PatrolAisle-v1), by dynamic programming.

People do not react to the robot (it hangs overhead and has no shape), so a seed fixes the
whole future floor. Three steps:

1. **The entropy field** `E[t, c0]`: the entropy of frame t with the footprint's left
   column at background column c0, for every c0 at once (`entropy_field`). The left column
   is an integer, so a frame is a crop of one strip of the whole aisle drawn with the same
   sub-pixel people, and every window's grey-level histogram is a difference of cumulative
   per-column histograms. Only next to an edge that a person crosses does the frame differ
   from the crop (OpenCV clips there); those few columns are redrawn as the camera draws
   them. The field equals `reward.entropy` of the camera's frame at every position.
2. **Backward dynamic programming** over (unfolded position s along the rail, speed), the
   Bellman optimality equation on a grid (`backward`),

       V_t(s, v) = max_{v' within a_max/fps of v} r(E(fold(s), t), v') + V_{t+1}(s + v'/fps, v'),

   V_T = 0, with several speed levels per a_max/fps step plus the frame's oracle speed as
   candidates v', and V_{t+1} interpolated between grid points. s is the distance
   travelled; fold(s) reflects it at the aisle's ends. V depends on s only modulo one
   round trip, so the position grid is one round trip long and cyclic.
3. **The plan** (`forward`): from the true start, each step commands the candidate that
   maximises r + V_{t+1} at the true continuous state, with the env's own arithmetic, and
   is scored on the exact field. Replaying it in the env gives the return it reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .camera import SUBPIXEL_SHIFT, HEAD_RATIO, Camera, person_colours
from .config import PatrolConfig
from .env import PhysicalPatrolAisleEnv, accelerate, action_to_speed, speed_to_action
from .reward import gray, oracle_speed, reward

DS = 1 / 16
"""Default position step of the DP grid, m: one camera column at the defaults."""
LEVELS_PER_STEP = 2
"""Default speed levels per a_max/fps step of the DP grid."""


# --- the entropy field ----------------------------------------------------------------
def window_entropies(g: np.ndarray, width: int) -> np.ndarray:
    """Entropy (bits) of the grey-level histogram of every window g[:, c:c+width], for
    c = 0 .. cols - width, from cumulative per-column histograms of the uint8 image g.

    E = log2 N - (1/N) sum_i h_i log2 h_i with h the window's histogram, N its pixel count:
    the quantity `reward.entropy` computes for each window on its own."""
    h, _ = _window_histograms(g, width)
    n = g.shape[0] * width
    return math.log2(n) - _xlog2x(n)[h].sum(axis=1) / n


def _window_histograms(g: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Histograms (windows, levels) of every window over the grey levels present in g,
    and those levels."""
    cols = g.shape[1]
    present = np.bincount(g.ravel(), minlength=256) > 0
    index = np.cumsum(present) - 1  # grey value -> its index among the levels present
    n_levels = int(present.sum())
    codes = np.arange(cols)[None, :] * n_levels + index[g]
    h_col = np.bincount(codes.ravel(), minlength=cols * n_levels).reshape(cols, n_levels)
    cum = np.concatenate([np.zeros((1, n_levels), np.int64), np.cumsum(h_col, axis=0)])
    return cum[width:] - cum[:-width], np.flatnonzero(present)


@lru_cache(maxsize=4)
def _xlog2x(n: int) -> np.ndarray:
    """h log2 h for h = 0..n (0 log 0 = 0)."""
    h = np.arange(1, n + 1, dtype=np.float64)
    out = np.zeros(n + 1)
    out[1:] = h * np.log2(h)
    out.setflags(write=False)
    return out


EDGE_BAND = 5
"""Columns next to a footprint edge that are redrawn where a person crosses that edge:
OpenCV's clipping of anti-aliased shapes changed up to 4 in testing; a test checks that
every window's entropy equals the camera's."""
_CANVAS = 12  # columns of the small canvas on which an edge band is redrawn


def frame_entropies(camera: Camera, world) -> np.ndarray:
    """Entropy of the frame at every footprint position c0 = 0 .. columns - n for the
    world's current state: what `reward.entropy(camera.frame(world))` gives with the robot
    placed so that the footprint's left column is c0.

    The windows come from one strip (`Camera.strip`). Where a person's drawing reaches
    across a window's edge, the `EDGE_BAND` columns next to that edge are redrawn on a
    small canvas with the camera's own culling, centres and clipping (`_edge_bands`), and
    their histogram replaces the strip's there."""
    n = camera.size
    g = gray(camera.strip(world))
    h, levels = _window_histograms(g, n)
    E = math.log2(n * n) - _xlog2x(n * n)[h].sum(axis=1) / (n * n)
    c0, right = _crossed_edges(camera, world, len(h))
    if len(c0):
        first = np.where(right, c0 + n - EDGE_BAND, c0)  # strip column of each band
        strip_bands = g[:, first[:, None] + np.arange(EDGE_BAND)].transpose(1, 0, 2)
        delta = _edge_bands(camera, world, c0, right) - _histograms(strip_bands)
        dirty = np.unique(c0)
        hist = np.zeros((len(dirty), 256), np.int64)
        hist[:, levels] = h[dirty]
        for side in (False, True):  # a window has at most one left and one right band
            sel = right == side
            hist[np.searchsorted(dirty, c0[sel])] += delta[sel]
        E[dirty] = math.log2(n * n) - _xlog2x(n * n)[hist].sum(axis=1) / (n * n)
    return E


def _reach(camera: Camera, radius: float) -> float:
    """Half the width of the columns a disc of `radius` m touches when drawn, in pixels:
    the radius and the anti-aliased fringe (about 1 px), with a margin."""
    return radius * camera.s + 2.0


def _crossed_edges(camera: Camera, world, n_windows: int) -> tuple[np.ndarray, np.ndarray]:
    """Every (window c0, right edge?) whose edge a person's drawing reaches across."""
    u = world.people_positions()[:, 0] * camera.s  # centres, in strip columns
    c = np.arange(n_windows)
    reach = _reach(camera, camera.cfg.person_radius)
    sides = []
    for right, edge in ((False, c), (True, c + camera.size)):
        hit = (np.abs(u[None, :] - edge[:, None]) < reach).any(axis=1)
        sides.append((c[hit], np.full(int(hit.sum()), right)))
    return np.concatenate([s[0] for s in sides]), np.concatenate([s[1] for s in sides])


def _edge_bands(camera: Camera, world, c0: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(sides, 256) histograms of the `EDGE_BAND` columns at the left (or right) edge of the
    frames with left column c0, drawn as `Camera.frame` draws them: the people it draws
    (its in-view test), at its fixed-point centres, clipped at that edge."""
    n, s, cfg = camera.size, camera.s, camera.cfg
    col0 = np.where(right, n - _CANVAS, 0)  # frame column of each canvas's first column
    canvas = _canvases(camera)[c0 + col0]  # background, (sides, n, _CANVAS, 3)
    p, r, w = world.people_positions(), cfg.person_radius, cfg.w_fov
    x0 = (c0 / s)[:, None]
    in_view = ((p[:, 0] > x0 - r) & (p[:, 0] < x0 + w + r)
               & (p[:, 1] > camera.y0 - r) & (p[:, 1] < camera.y0 + w + r))
    # fixed-point centres exactly as Camera._pixels computes them, then in canvas columns
    u = np.round(((p[:, 0] - x0) * s - 0.5) * (1 << SUBPIXEL_SHIFT)).astype(np.int64)
    u -= (col0 << SUBPIXEL_SHIFT)[:, None]
    v = np.round(((p[:, 1] - camera.y0) * s - 0.5) * (1 << SUBPIXEL_SHIFT)).astype(np.int64)
    band0 = np.where(right, _CANVAS - EDGE_BAND, 0)[:, None]  # band's first canvas column
    off = np.abs((u + (1 << (SUBPIXEL_SHIFT - 1))) / (1 << SUBPIXEL_SHIFT) - (band0 + EDGE_BAND / 2))
    drawn = in_view & (off < EDGE_BAND / 2 + _reach(camera, r))  # with the head: skipping far heads changed pixels
    line = cv2.LINE_AA if cfg.antialias else cv2.LINE_8
    r_body = int(round(r * s * (1 << SUBPIXEL_SHIFT)))
    r_head = int(round(r * s * (1 << SUBPIXEL_SHIFT) * HEAD_RATIO))
    colours = [person_colours(kind, look) for kind, look in zip(world.kind, world.look)]
    ks, idx = np.nonzero(drawn)  # row-major: each canvas's people in index order
    for k, i, uu in zip(ks.tolist(), idx.tolist(), u[ks, idx].tolist()):
        centre = (uu, int(v[i]))
        cv2.circle(canvas[k], centre, r_body, colours[i][0], -1, line, SUBPIXEL_SHIFT)
        cv2.circle(canvas[k], centre, r_head, colours[i][1], -1, line, SUBPIXEL_SHIFT)
    g = cv2.cvtColor(canvas.reshape(-1, _CANVAS, 3), cv2.COLOR_RGB2GRAY)
    g = g.reshape(len(c0), n, _CANVAS)
    return _histograms(g[np.arange(len(c0))[:, None], :, band0 + np.arange(EDGE_BAND)])


@lru_cache(maxsize=4)
def _canvases(camera: Camera) -> np.ndarray:
    """The background of every small canvas: [c] = the camera's rows, columns c..c+_CANVAS."""
    rows = camera.background[camera.row0:camera.row0 + camera.size]
    starts = np.arange(rows.shape[1] - _CANVAS + 1)
    out = np.ascontiguousarray(rows[:, starts[:, None] + np.arange(_CANVAS)].transpose(1, 0, 2, 3))
    out.setflags(write=False)
    return out


def _histograms(images: np.ndarray) -> np.ndarray:
    """(k, 256) grey-level histograms of k uint8 images (k, ...)."""
    k = len(images)
    codes = np.arange(k).reshape((k,) + (1,) * (images.ndim - 1)) * 256 + images
    return np.bincount(codes.ravel(), minlength=k * 256).reshape(k, 256)


def entropy_field(cfg: PatrolConfig, seed: int) -> np.ndarray:
    """E[t, c0], (horizon, columns - frame_size + 1): the entropy of frame t (the one the
    speed of step t is chosen on) with the footprint's left column at c0, in the episode
    `PatrolAisle-v1` (or v0) runs after `reset(seed=seed)`, whatever the robot does."""
    env = PhysicalPatrolAisleEnv(cfg)
    env.reset(seed=seed)
    world, camera = env.world, env.camera
    E = np.empty((cfg.horizon, camera.background.shape[1] - camera.size + 1))
    for t in range(cfg.horizon):
        if t:
            world.step(0.0)  # the robot's speed does not touch the people
        E[t] = frame_entropies(camera, world)
    return E


# --- the dynamic programme ------------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """The DP's grid for one config: cyclic position cells of one round trip, speed levels."""
    ds: float
    """Position step, m (one round trip divided into a whole number of cells)."""
    speeds: np.ndarray
    """Speed levels v_min = v_0 < ... < v_K = v_max, m/s."""
    reach: int
    """Levels reachable in one frame: |k' - k| <= reach, so |v' - v| <= a_max / fps."""
    round_trip: float
    """Length of one round trip along the rail, 2 (x_max - x_min), m."""

    @classmethod
    def make(cls, cfg: PatrolConfig, ds: float = DS,
             levels_per_step: int = LEVELS_PER_STEP) -> "Grid":
        if not ds > 0 or not levels_per_step >= 1:
            raise ValueError(f"need ds > 0 and levels_per_step >= 1, got {ds}, "
                             f"{levels_per_step}")
        step = cfg.a_max / cfg.fps
        k = math.ceil((cfg.v_max - cfg.v_min) / (step / levels_per_step) - 1e-9)
        speeds = np.linspace(cfg.v_min, cfg.v_max, k + 1)
        reach = int(math.floor(step / (speeds[1] - speeds[0]) + 1e-9))
        trip = 2 * (cfg.aisle_length - cfg.w_fov)
        return cls(trip / round(trip / ds), speeds, reach, trip)

    @property
    def n_cells(self) -> int:
        return int(round(self.round_trip / self.ds))


def fold(s, cfg: PatrolConfig):
    """Robot position x (m) after driving a distance s from x_min, turning back at the ends."""
    trip = 2 * (cfg.aisle_length - cfg.w_fov)
    u = np.mod(s, trip)
    return cfg.w_fov / 2 + np.where(u <= trip / 2, u, trip - u)


def footprint_column(x, cfg: PatrolConfig, n_windows: int):
    """The footprint's left background column at robot position x, as `Camera.origin`."""
    return np.clip(np.round((np.asarray(x) - cfg.w_fov / 2) * cfg.px_per_m).astype(np.int64),
                   0, n_windows - 1)


def backward(E: np.ndarray, cfg: PatrolConfig, grid: Grid) -> np.ndarray:
    """Solve V_t(s, v_k) = max_{v'} r(E(fold(s), t), v') + V_{t+1}(s + v'/fps, v') backwards
    from V_T = 0 on the grid. The candidates v' are the levels within reach of v_k and, if
    it is within a_max/fps of v_k, the frame's oracle speed v* (off the speed grid; it
    earns the step's best reward). V_{t+1} is linear in s between cells, and bilinear at v*.

    Returns V, (T + 1, cells, levels) float32: V[t, j, k] at s = j * ds, v = v_k."""
    T, J, v = E.shape[0], grid.n_cells, grid.speeds
    K = len(v)
    s = np.arange(J) * grid.ds
    cols = footprint_column(fold(s, cfg), cfg, E.shape[1])
    shift = v / cfg.fps / grid.ds  # cells travelled in one frame at each level
    i, f = np.floor(shift).astype(np.int64), shift - np.floor(shift)
    flat0 = ((np.arange(J)[:, None] + i) % J) * K + np.arange(K)
    flat1 = ((np.arange(J)[:, None] + i + 1) % J) * K + np.arange(K)
    gain = v / (cfg.fps * cfg.w_fov)
    step = cfg.a_max / cfg.fps
    V = np.zeros((T + 1, J, K), np.float32)
    Vt = np.zeros((J, K))
    for t in range(T - 1, -1, -1):
        Vf = Vt.ravel()
        e = E[t, cols]
        Q = -np.abs(cfg.e_d - e[:, None] * gain) + (1 - f) * Vf[flat0] + f * Vf[flat1]
        v_star = oracle_speed(e, cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
        q_star = (-np.abs(cfg.e_d - e * v_star / (cfg.fps * cfg.w_fov))
                  + interpolate(Vt, s + v_star / cfg.fps, v_star, grid))
        Vt = _window_max(Q, grid.reach)
        reachable = np.abs(v - v_star[:, None]) <= step * (1 + 1e-9)
        Vt = np.where(reachable, np.maximum(Vt, q_star[:, None]), Vt)
        V[t] = Vt
    return V


def interpolate(V1: np.ndarray, s, v, grid: Grid):
    """V1 (cells, levels) at unfolded positions s and speeds v in [v_min, v_max], bilinear."""
    J, K = V1.shape
    pos = np.asarray(s) / grid.ds
    j0 = np.floor(pos).astype(np.int64)
    a = pos - j0
    dv = grid.speeds[1] - grid.speeds[0]
    lev = np.clip((np.asarray(v) - grid.speeds[0]) / dv, 0, K - 1)
    k0 = np.minimum(np.floor(lev).astype(np.int64), K - 2)
    b = lev - k0
    j0, j1 = j0 % J, (j0 + 1) % J
    return ((1 - a) * ((1 - b) * V1[j0, k0] + b * V1[j0, k0 + 1])
            + a * ((1 - b) * V1[j1, k0] + b * V1[j1, k0 + 1]))


def _window_max(Q: np.ndarray, n: int) -> np.ndarray:
    """max over k' in [k - n, k + n] (within 0..K-1) of Q[:, k'], for every k."""
    best = Q.copy()
    for o in range(1, n + 1):
        np.maximum(best[:, :-o], Q[:, o:], out=best[:, :-o])
        np.maximum(best[:, o:], Q[:, :-o], out=best[:, o:])
    return best


@dataclass
class Plan:
    """A speed schedule for one episode of PatrolAisle-v1 and what it earns there."""
    seed: int
    commands: np.ndarray
    """v_cmd_t, m/s, for t = 0..T-1: the speed commanded at step t (a grid level or the
    frame's oracle speed)."""
    speeds: np.ndarray
    """v'_t, m/s: the speed of step t (within a_max/fps of v'_{t-1}; v'_{-1} = v_min)."""
    rewards: np.ndarray
    """Eq. 2 for step t, on the exact frame the robot sees at step t."""
    positions: np.ndarray
    """Robot position when frame t is taken, m."""
    value: float
    """The DP's own estimate V_0(start) (on the grid; `ret` is what the plan earns)."""

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())

    def actions(self, cfg: PatrolConfig) -> np.ndarray:
        """(T, 1) float64 actions: commanding them reproduces `speeds` bit for bit."""
        return speed_to_action(self.commands, cfg)[:, None]


def forward(E: np.ndarray, V: np.ndarray, cfg: PatrolConfig, grid: Grid, seed: int) -> Plan:
    """Act on the DP's values from the true state: at each step command, among the levels
    within reach and the frame's oracle speed, the one that maximises
    r(E_t at the true position, v') + V_{t+1}(s + v'/fps, v'), and score the step on the
    exact field.

    Speeds and positions are computed with the env's own arithmetic (`action_to_speed`,
    `accelerate`, the world's turn-back rule), so that a replay reaches the same float
    positions: the footprint's column rounds (x - w_fov/2) * px_per_m, and positions on
    the speed grid often land on exact half pixels, where one ulp decides the column."""
    levels = grid.speeds
    x_min, x_max = cfg.w_fov / 2, cfg.aisle_length - cfg.w_fov / 2  # as World's
    x, direction, v = x_min, 1.0, cfg.v_min
    commands, speeds, positions, rewards = [], [], [], []
    for t in range(E.shape[0]):
        s = x - x_min if direction > 0 else grid.round_trip - (x - x_min)
        e_f = float(E[t, footprint_column(x, cfg, E.shape[1])])
        step = cfg.a_max / cfg.fps
        near = levels[np.abs(levels - v) <= step * (1 + 1e-9)]
        cand = np.append(near, oracle_speed(e_f, cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max))
        cmd = [action_to_speed(float(speed_to_action(c, cfg)), cfg) for c in cand]
        vs = np.array([accelerate(v, c, cfg) for c in cmd])
        q = reward(e_f, vs, cfg.e_d, cfg.fps, cfg.w_fov) + interpolate(V[t + 1], s + vs / cfg.fps,
                                                                        vs, grid)
        best = int(np.argmax(q))
        v = float(vs[best])
        commands.append(cand[best])
        speeds.append(v)
        positions.append(x)
        rewards.append(reward(e_f, v, cfg.e_d, cfg.fps, cfg.w_fov))
        x, direction = _drive(x, direction, v / cfg.fps, x_min, x_max)
    return Plan(seed, np.array(commands), np.array(speeds), np.array(rewards),
                np.array(positions), float(V[0, 0, 0]))


def _drive(x: float, direction: float, distance: float, x_min: float, x_max: float):
    """`World._drive`'s arithmetic: move along the rail, turning back at the ends."""
    x = x + direction * distance
    while not (x_min <= x <= x_max):
        if x > x_max:
            x, direction = 2 * x_max - x, -1.0
        else:
            x, direction = 2 * x_min - x, 1.0
    return x, direction


def optimal_plan(cfg: PatrolConfig, seed: int, ds: float = DS,
                 levels_per_step: int = LEVELS_PER_STEP, E: np.ndarray | None = None) -> Plan:
    """The hindsight-optimal speed schedule of episode `seed` of PatrolAisle-v1, optimal on
    the DP's grid (`ds`, `levels_per_step`).

    Contract: replaying `plan.actions(cfg)` in `gym.make(ENV_ID_V1, config=cfg)` after
    `reset(seed=seed)` visits `plan.positions` at `plan.speeds` and earns `plan.rewards`
    step by step (up to float rounding of E). Pass `E = entropy_field(cfg, seed)` to reuse
    a field. Memory: V is (horizon + 1) x cells x levels float32, 230 MB at the defaults."""
    E = entropy_field(cfg, seed) if E is None else E
    grid = Grid.make(cfg, ds, levels_per_step)
    return forward(E, backward(E, cfg, grid), cfg, grid, seed)
