"""The robot's top-down camera and the overview picture of the aisle, drawn with OpenCV.

The camera sees a square footprint of `w_fov` x `w_fov` metres centred under the robot
and renders it to a `frame_size` x `frame_size` RGB uint8 frame. The static floor is drawn
once per config into a background strip; a frame is a slice of that strip plus the few
people in view. The footprint's left edge snaps to the strip's pixel grid (1/px_per_m m,
6.25 cm at the defaults); people are drawn at sub-pixel positions.

Image axes: row <-> y (across the aisle), column <-> x (along the rail).

The floor is deliberately quiet: one flat grey and two lane lines parallel to the rail,
each exactly one pixel row, crisp, so that they cover the same share of every frame. An
empty frame then has two grey levels and a low, constant entropy, and people raise it
(the entropy chapter shows why that range matters).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from .config import PatrolConfig
from .world import WORKER, World

FLOOR = (92, 94, 98)
LANE = (214, 184, 52)
SHELF = (58, 64, 74)
RAIL = (30, 30, 30)
ROBOT = (220, 40, 40)
WORKER_VEST = ((255, 128, 0), (250, 200, 30))        # hi-vis orange and yellow
VISITOR_SHIRT = ((150, 20, 30), (40, 170, 60), (90, 150, 230), (240, 120, 170), (235, 235, 235))
HEAD = ((25, 25, 25), (60, 40, 25), (105, 105, 105), (250, 220, 40))  # last: a worker's helmet
# Every colour has its own BT.601 luma, at least 10 grey levels from any other and from the
# floor (94) and lanes (178): 25 44 60 105 119 141 151 162 196 208 235. Two colours with one
# luma would share a histogram bin, and the entropy could not tell them apart.
GOODS = ((170, 120, 70), (190, 60, 50), (60, 120, 180), (200, 180, 90), (90, 150, 90))
LANE_INSET = 0.35  # m from each shelf front; a lane line is one pixel row at camera scale
HEAD_RATIO = 0.5  # head radius / shoulder radius
SUBPIXEL_SHIFT = 4  # cv2 fixed-point bits: sub-pixel positions in 1/16 px


class Camera:
    """Renders frames and people masks for one config. Reuse it across episodes."""

    def __init__(self, cfg: PatrolConfig):
        self.cfg = cfg
        self.s = cfg.px_per_m
        self.size = cfg.frame_size
        self.y0 = cfg.aisle_width / 2 - cfg.w_fov / 2  # the footprint's first row, m
        self.background = _floor_strip(cfg)
        self.row0 = int(round((self.y0 + cfg.shelf_depth) * self.s))  # footprint's top row in the strip
        self._line = cv2.LINE_AA if cfg.antialias else cv2.LINE_8

    # --- geometry -------------------------------------------------------------------
    def origin(self, world: World) -> tuple[int, float]:
        """Background column of the footprint's left edge, and that edge in metres."""
        c0 = int(round((world.robot_x - self.cfg.w_fov / 2) * self.s))
        c0 = min(max(c0, 0), self.background.shape[1] - self.size)
        return c0, c0 / self.s

    def in_view(self, world: World, positions: np.ndarray | None = None) -> np.ndarray:
        """Indices of the people whose bounding square (centre +- person_radius) overlaps
        the footprint: everyone drawn in the frame, and a few beyond its corners."""
        p = world.people_positions() if positions is None else positions
        x0, y0 = self.origin(world)[1], self.y0
        r, w = self.cfg.person_radius, self.cfg.w_fov
        return np.flatnonzero((p[:, 0] > x0 - r) & (p[:, 0] < x0 + w + r)
                              & (p[:, 1] > y0 - r) & (p[:, 1] < y0 + w + r))

    def _pixels(self, world: World, positions: np.ndarray, x0: float | None = None) -> np.ndarray:
        """Fixed-point pixel centres (col, row) for cv2, scaled by 2**SUBPIXEL_SHIFT, in an
        image whose column 0 starts at x0 along the aisle (default: the footprint's left edge)."""
        if x0 is None:
            _, x0 = self.origin(world)
        uv = (positions - (x0, self.y0)) * self.s - 0.5  # pixel centres sit at +0.5
        return np.round(uv * (1 << SUBPIXEL_SHIFT)).astype(np.int64)

    # --- rendering ------------------------------------------------------------------
    def frame(self, world: World, exclude=()) -> np.ndarray:
        """The camera frame, RGB uint8 (H, W, 3); people in `exclude` are left out."""
        c0, _ = self.origin(world)
        img = self.background[self.row0:self.row0 + self.size, c0:c0 + self.size].copy()
        p = world.people_positions()
        idx = self.in_view(world, p)
        if len(exclude):
            idx = np.setdiff1d(idx, exclude)
        self._draw_people(img, world, p, idx, self._line)
        return img

    def people_mask(self, world: World, people=None) -> np.ndarray:
        """Bool (H, W) mask of the pixels whose centres a person covers (no anti-aliasing)."""
        p = world.people_positions()
        idx = self.in_view(world, p) if people is None else people
        mask = np.zeros((self.size, self.size), np.uint8)
        r = int(round(self.cfg.person_radius * self.s * (1 << SUBPIXEL_SHIFT)))
        for (u, v) in self._pixels(world, p[idx]):
            cv2.circle(mask, (int(u), int(v)), r, 1, -1, cv2.LINE_8, SUBPIXEL_SHIFT)
        return mask.astype(bool)

    def person_masks(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """The people in view and one bool (H, W) mask for each of them."""
        idx = self.in_view(world)
        masks = np.stack([self.people_mask(world, [i]) for i in idx]) if len(idx) else \
            np.zeros((0, self.size, self.size), bool)
        return idx, masks

    def strip(self, world: World) -> np.ndarray:
        """The camera's rows of the whole aisle with every person drawn as `frame` draws
        them: RGB uint8 (frame_size, aisle columns, 3). Its columns c0..c0+n-1 are the frame
        taken with the footprint's left column at c0, except within a few pixels of an edge
        that a person crosses (OpenCV clips anti-aliased shapes at the image border)."""
        img = self.background[self.row0:self.row0 + self.size].copy()
        p = world.people_positions()
        self._draw_people(img, world, p, np.arange(len(p)), self._line, x0=0.0)
        return img

    def _draw_people(self, img, world: World, p, idx, line, x0: float | None = None) -> None:
        r = self.cfg.person_radius * self.s * (1 << SUBPIXEL_SHIFT)
        uv = self._pixels(world, p[idx], x0) if len(idx) else ()
        for i, (u, v) in zip(idx, uv):
            body, head = person_colours(world.kind[i], world.look[i])
            c = (int(u), int(v))
            cv2.circle(img, c, int(round(r)), body, -1, line, SUBPIXEL_SHIFT)
            cv2.circle(img, c, int(round(r * HEAD_RATIO)), head, -1, line, SUBPIXEL_SHIFT)


def person_colours(kind: int, look: int) -> tuple[tuple, tuple]:
    """(body, head) colours: workers in hi-vis with a helmet, visitors in varied clothes."""
    if kind == WORKER:
        return WORKER_VEST[look % len(WORKER_VEST)], HEAD[-1]
    return VISITOR_SHIRT[look % len(VISITOR_SHIRT)], HEAD[(look // 7) % (len(HEAD) - 1)]


@lru_cache(maxsize=8)
def _floor_strip(cfg: PatrolConfig) -> np.ndarray:
    """The static aisle at camera resolution, shelving rows included: (rows, cols, 3)."""
    s, W, D = cfg.px_per_m, cfg.aisle_width, cfg.shelf_depth
    h, w = int(round((W + 2 * D) * s)), int(round(cfg.aisle_length * s))
    img = np.empty((h, w, 3), np.uint8)
    img[:] = FLOOR
    img[: int(round(D * s))] = SHELF
    img[int(round((D + W) * s)):] = SHELF
    for y in _lane_rows(cfg, s):  # crisp lines parallel to the rail
        img[y] = LANE
    img.setflags(write=False)
    return img


def _lane_rows(cfg: PatrolConfig, s: float) -> tuple[int, int]:
    D, W = cfg.shelf_depth, cfg.aisle_width
    return int((D + LANE_INSET) * s), int((D + W - LANE_INSET) * s)


# --- the overview (render_mode="rgb_array") ---------------------------------------------
OVERVIEW_PX_PER_M = 20


@lru_cache(maxsize=8)
def _overview_background(cfg: PatrolConfig) -> np.ndarray:
    """Shelving with goods of several colours (a fixed layout), floor, lanes and the rail."""
    s, W, D, L = OVERVIEW_PX_PER_M, cfg.aisle_width, cfg.shelf_depth, cfg.aisle_length
    h, w = int(round((W + 2 * D) * s)), int(round(L * s))
    img = np.empty((h, w, 3), np.uint8)
    img[:] = FLOOR
    rng = np.random.default_rng(12345)  # the warehouse is the same every episode
    for top in (0, int(round((D + W) * s))):
        img[top:top + int(D * s)] = SHELF
        x = 0.0
        while x < L:
            bw = rng.uniform(0.4, 1.2)
            colour = GOODS[rng.integers(len(GOODS))]
            x1, x2 = int(x * s) + 2, int(min(x + bw, L) * s) - 2
            y1, y2 = top + 3 + int(rng.integers(0, 4)), top + int(D * s) - 3 - int(rng.integers(0, 4))
            if x2 > x1:
                cv2.rectangle(img, (x1, y1), (x2, y2), colour, -1)
            x += bw
    for y in _lane_rows(cfg, s):
        img[y:y + 2] = LANE
    rail = int(round((D + W / 2) * s))
    cv2.line(img, (0, rail), (w - 1, rail), RAIL, 1)
    img.setflags(write=False)
    return img


def render_overview(world: World, camera: Camera) -> np.ndarray:
    """The whole aisle from above: shelves, crowd zones, people, robot and its footprint."""
    cfg, s = world.cfg, OVERVIEW_PX_PER_M
    img = _overview_background(cfg).copy()
    D = cfg.shelf_depth
    for z in world.zones:  # crowd zones: a band along both shelf fronts
        x1, x2 = int(z.start * s), int(z.end * s)
        for y in (int(D * s) - 4, int((D + cfg.aisle_width) * s)):
            img[y:y + 4, x1:x2] = (255, 255, 255)
    p = world.people_positions()
    for i, (x, y) in enumerate(p):
        body, head = person_colours(world.kind[i], world.look[i])
        c = (int(round(x * s * 16)), int(round((y + D) * s * 16)))
        cv2.circle(img, c, int(cfg.person_radius * s * 16), body, -1, cv2.LINE_AA, 4)
        cv2.circle(img, c, int(cfg.person_radius * HEAD_RATIO * s * 16), head, -1, cv2.LINE_AA, 4)
    _, x0 = camera.origin(world)
    y0 = camera.y0 + D
    cv2.rectangle(img, (int(x0 * s), int(y0 * s)),
                  (int((x0 + cfg.w_fov) * s) - 1, int((y0 + cfg.w_fov) * s) - 1), ROBOT, 1)
    rx, ry = world.robot_x * s, (D + cfg.aisle_width / 2) * s
    cv2.rectangle(img, (int(rx - 6), int(ry - 4)), (int(rx + 6), int(ry + 4)), ROBOT, -1)
    return img
