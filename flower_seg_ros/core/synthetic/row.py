"""A drive along an orchard row: rendered blossoms placed in 3-D on the trees, a moving camera.

The row runs along the map's x axis; its trunks stand ``tree_spacing`` apart on the line
``y = camera_range``, and their canopy is the vertical plane through them, from
``CANOPY_BOTTOM`` to ``CANOPY_BOTTOM + 2 * TILE_HEIGHT`` metres above the ground. The canopy's
look is the renderer's (:func:`~flower_seg_ros.core.synthetic.render.render_scene`, one scene
per ``TILE_WIDTH`` × ``TILE_HEIGHT`` tile), rendered at the camera's pixel size at that range, so
every blossom of the scenes is a blossom at a known 3-D position on a known tree. Ground below
and sky above, no flowers beyond the first and last trees' halves of the spacing.

A pinhole camera (optical axis level, looking across the row at +y) drives along
``y = 0`` at ``camera_height`` and ``speed``, one frame every ``1 / rate`` seconds, from where
the first tree's cell enters the view to where the last one's leaves it. Each frame is the
canopy seen through the camera's true pose (with a small attitude wobble the odometry does not
know), blurred by the motion during ``exposure``. The odometry (``odom -> base_link``) is the
true path with a random-walk error (``odometry_noise`` metres per metre driven, along and
across) and a scale drift (``odometry_drift``, a fraction of the distance driven).

A frame can come with its depth image (:meth:`RowDrive.depth_image`): each pixel's depth along
the optical axis (its point's z in the optical frame, as depth cameras give it), exact from the
true pose, where its ray meets the canopy plane within the canopy's height; 0 (no depth) above
and below it (sky, ground) and where the ray does not meet the plane.

Truth: every blossom's tree (nearest trunk, as the mapper assigns them), whether it is
visible (at least ``MIN_VISIBLE_FRACTION`` of its disc unoccluded and at least
``MIN_VISIBLE_PIXELS`` pixels, with its centre inside some frame) and, per frame, the instance
image (blossom id per pixel, 0 = none) from which ideal detections are made.
"""

from dataclasses import dataclass, replace
import math

import cv2
from flower_seg_ros.core.bloom_map.geometry import Transform
from flower_seg_ros.core.synthetic.render import render_scene
from flower_seg_ros.core.synthetic.row_config import RowDriveConfig
from flower_seg_ros.core.synthetic.textures import smooth_noise
import numpy as np
from scipy import ndimage

TILE_WIDTH = 2.0                 # m of canopy per rendered scene (AppleA's 3:2 frame)
TILE_HEIGHT = TILE_WIDTH / 1.5
CANOPY_BOTTOM = 0.5              # m above the ground
SKY_TOP = 3.6                    # m: the top of what is drawn
MIN_VISIBLE_FRACTION = 0.3
MIN_VISIBLE_PIXELS = 30         # the counting's smallest flower (min_flower_area)
#: The optical frame in base_link (x forward along the row, y left, z up): looking left.
BASE_TO_OPTICAL_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
START_STAMP_NS = 1_767_225_600 * 10 ** 9   # 2026-01-01T00:00:00Z


@dataclass
class RowFrame:
    """One frame of the drive."""

    index: int
    stamp_ns: int
    image: np.ndarray            # uint8 H×W×3 RGB
    instances: np.ndarray        # int32 H×W: blossom id + 1, 0 = no blossom
    camera_to_map: Transform     # the true pose of the optical frame
    depth: np.ndarray = None     # float32 H×W metres (optical z), 0 = none; None unless asked


class RowDrive:
    """A rendered row and the drive along it; see the module docstring.

    Rendering the canopy happens once, here (seconds to a minute at full size); frames are
    made on demand by :meth:`frames`.
    """

    def __init__(self, config=None, **overrides):
        config = replace(config or RowDriveConfig(), **overrides)
        self.config = config
        c = config
        self.tree_x = np.arange(int(c.trees)) * c.tree_spacing
        self.pixel = c.camera_range / c.focal          # m per canopy pixel, as seen
        cell_low, cell_high = -c.tree_spacing / 2, self.tree_x[-1] + c.tree_spacing / 2
        self.path_start = cell_low - c.view_width / 2
        self.path_end = cell_high + c.view_width / 2
        n_frames = int(math.floor((self.path_end - self.path_start) / c.speed * c.rate)) + 1
        self.frame_times = np.arange(n_frames) / c.rate
        rng = np.random.default_rng([int(c.seed), 4711])
        self._render_canopy(rng, cell_low, cell_high)
        self._make_odometry(rng)
        self._wobble = np.radians(c.wobble_deg) * rng.standard_normal((n_frames, 3))
        self._visible_in_frames()

    # ----------------------------------------------------------------- the canopy
    def _render_canopy(self, rng, cell_low, cell_high):
        c = self.config
        margin = c.view_width / 2 + 0.5
        self.x_min = self.path_start - margin
        x_max = self.path_end + margin
        width = int(math.ceil((x_max - self.x_min) / self.pixel))
        height = int(math.ceil(SKY_TOP / self.pixel))
        tile_w = int(round(TILE_WIDTH / self.pixel))
        tile_h = int(round(TILE_HEIGHT / self.pixel))
        canvas = np.empty((height, width, 3), np.uint8)
        flowers = np.zeros((height, width), bool)
        instances = np.zeros((height, width), np.int32)
        blossoms, first = [], 0
        self._fill_sky_and_ground(rng, canvas)
        top = self._row_of(CANOPY_BOTTOM + 2 * TILE_HEIGHT)
        n_tiles = int(math.ceil(width / tile_w))
        for j in range(2):
            for i in range(n_tiles):
                scene = render_scene(c.species, int(rng.integers(0, 2 ** 31)),
                                     shape=(tile_h, tile_w))
                y0, x0 = top + j * tile_h, i * tile_w
                h, w = min(tile_h, height - y0), min(tile_w, width - x0)
                canvas[y0:y0 + h, x0:x0 + w] = scene.image[:h, :w]
                flowers[y0:y0 + h, x0:x0 + w] = scene.flower_mask[:h, :w]
                # Each blossom's disc, smaller ones on top, inside its own tile and cut to
                # the tile's flower pixels (a disc never takes a neighbour tile's petals).
                local = np.zeros((h, w), np.int32)
                tile = scene.meta['blossoms']
                for index in np.argsort(-tile[:, 2], kind='stable'):
                    col, row, radius = tile[index]
                    cv2.circle(local, (int(round(col * 16)), int(round(row * 16))),
                               max(1, int(round(radius * 1.15 * 16))),
                               first + int(index) + 1, -1, cv2.LINE_8, 4)
                local[~scene.flower_mask[:h, :w]] = 0
                instances[y0:y0 + h, x0:x0 + w] = local
                blossoms.append(tile + [x0, y0, 0.0])
                first += len(tile)
        blossoms = np.concatenate(blossoms)
        # No canopy beyond the first and the last tree's cells: a hedge of leaves, blurred.
        low, high = self._column_of(cell_low), self._column_of(cell_high)
        sigma = max(2.0, 0.02 / self.pixel)
        pad = int(3 * sigma) + 1
        for a, b in ((0, max(low, 0)), (min(high, width), width)):
            if b > a:
                part = slice(max(0, a - pad), min(width, b + pad))
                blurred = cv2.GaussianBlur(canvas[:, part], (0, 0), sigma)
                canvas[:, a:b] = blurred[:, a - part.start:b - part.start]
                flowers[:, a:b] = False
                instances[:, a:b] = 0
        # A blossom is where its visible pixels are (its disc's centre if none are left).
        labels = np.arange(1, len(blossoms) + 1)
        visible_px = np.bincount(instances.ravel(), minlength=len(blossoms) + 1)[1:]
        where = np.flatnonzero(instances.ravel())
        ids = instances.ravel()[where]
        rows, cols = np.divmod(where, width)
        n = len(blossoms) + 1
        with np.errstate(invalid='ignore', divide='ignore'):
            centre_col = np.bincount(ids, cols, n)[labels] / visible_px
            centre_row = np.bincount(ids, rows, n)[labels] / visible_px
        seen = visible_px > 0
        blossoms[seen, 0], blossoms[seen, 1] = centre_col[seen], centre_row[seen]
        keep = seen | ((blossoms[:, 0] >= low) & (blossoms[:, 0] < high))
        disc = np.pi * blossoms[:, 2] ** 2
        self.canvas, self.instances = canvas, instances
        # Blossoms in 3-D: on the canopy plane (y = camera_range). Those outside the trees'
        # cells with nothing visible are no tree's: they are left out of the truth.
        self.blossom_xyz = np.stack([self.x_min + (blossoms[:, 0] + 0.5) * self.pixel,
                                     np.full(len(blossoms), c.camera_range),
                                     SKY_TOP - (blossoms[:, 1] + 0.5) * self.pixel], 1)
        self.blossom_tree = np.abs(self.blossom_xyz[:, :1] - self.tree_x[None]).argmin(axis=1)
        self.blossom_tree[~keep] = -1
        self.unoccluded = ((visible_px >= MIN_VISIBLE_PIXELS)
                           & (visible_px >= MIN_VISIBLE_FRACTION * disc))

    def _row_of(self, z):
        return int(round((SKY_TOP - z) / self.pixel))

    def _column_of(self, x):
        return int(round((x - self.x_min) / self.pixel))

    def _fill_sky_and_ground(self, rng, canvas):
        h, w = canvas.shape[:2]
        ground = self._row_of(CANOPY_BOTTOM + 0.1)
        sky = np.array([175, 200, 230], np.float32)
        grass = np.array([80, 110, 50], np.float32)
        noise = smooth_noise(rng, (h, min(w, 4096)), (20, 40), octaves=2)
        noise = np.tile(noise, (1, int(math.ceil(w / noise.shape[1]))))[:, :w]
        rows = np.arange(h)[:, None]
        colour = np.where((rows >= ground)[..., None], grass, sky)
        canvas[:] = np.clip(colour * (1.0 + 0.12 * noise[..., None]), 0, 255).astype(np.uint8)

    # ----------------------------------------------------------------- poses
    def _make_odometry(self, rng):
        c = self.config
        duration = self.frame_times[-1] if len(self.frame_times) else 0.0
        n = int(math.ceil(duration * c.tf_rate)) + 2
        self.odometry_times = np.arange(n) / c.tf_rate
        step = c.speed / c.tf_rate
        walk = c.odometry_noise * math.sqrt(step) * rng.standard_normal((n, 2))
        walk[0] = 0.0
        walk = np.cumsum(walk, axis=0)
        self._odometry_walk = walk
        self.odometry_xy = self.odometry_path(c.odometry_drift)

    def odometry_path(self, drift):
        """Return the (n, 2) odometry x, y at :attr:`odometry_times` with scale ``drift``.

        The random walk is the drive's own; only the scale error changes, so one rendered
        drive measures what a drift does.
        """
        driven = self.config.speed * self.odometry_times
        return np.stack([self.path_start + driven * (1 + drift) + self._odometry_walk[:, 0],
                         self._odometry_walk[:, 1]], 1)

    def odometry_camera_to_map(self, index, odometry_xy=None):
        """Return the optical frame's pose at frame ``index`` as the odometry has it.

        The odometry (``odometry_xy``, default the drive's) interpolated linearly at the
        frame's time, as tf2 interpolates ``odom -> base_link``, then the static camera mount.
        """
        xy = self.odometry_xy if odometry_xy is None else odometry_xy
        t = self.frame_times[index]
        x = np.interp(t, self.odometry_times, xy[:, 0])
        y = np.interp(t, self.odometry_times, xy[:, 1])
        return Transform(np.eye(3), np.array([x, y, 0.0])) @ self.base_to_optical()

    def true_base_x(self, t):
        """Return the true x of base_link at ``t`` seconds after the start."""
        return self.path_start + self.config.speed * np.asarray(t, dtype=np.float64)

    def base_to_optical(self):
        """Return base_link -> optical frame (static): at camera_height, looking left (+y)."""
        return Transform(BASE_TO_OPTICAL_ROTATION, np.array([0.0, 0.0,
                                                             self.config.camera_height]))

    def true_camera_to_map(self, index):
        """Return the optical frame's true pose in the map at frame ``index``."""
        wobble = self._wobble[index]
        rx, ry, rz = wobble
        jitter = Transform.from_quaternion([0, 0, 0], [rx / 2, ry / 2, rz / 2, 1.0])
        base = Transform(np.eye(3), np.array([self.true_base_x(self.frame_times[index]), 0, 0]))
        return base @ self.base_to_optical() @ jitter

    def stamp_ns(self, t):
        """Return the stamp (ns since the epoch) of ``t`` seconds after the start."""
        return START_STAMP_NS + int(round(float(t) * 1e9))

    # ----------------------------------------------------------------- frames
    def frames(self, indices=None, depth=False):
        """Yield the :class:`RowFrame` of each index (all frames by default), in order.

        ``depth``: with each frame's depth image (:attr:`RowFrame.depth`).
        """
        for index in (range(len(self.frame_times)) if indices is None else indices):
            yield self.frame(int(index), depth=depth)

    def frame(self, index, depth=False):
        """Render frame ``index`` (``depth``: with its :meth:`depth_image`)."""
        c = self.config
        pose = self.true_camera_to_map(index)
        crop, homography = self._canvas_homography(pose)
        size = (c.image_width, c.image_height)
        flags = cv2.WARP_INVERSE_MAP
        image = cv2.warpPerspective(self.canvas[crop], homography, size,
                                    flags=flags | cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE)
        instances = cv2.warpPerspective(self.instances[crop].astype(np.float32), homography,
                                        size, flags=flags | cv2.INTER_NEAREST,
                                        borderMode=cv2.BORDER_CONSTANT).astype(np.int32)
        blur = c.speed * c.exposure * c.focal / c.camera_range
        if blur >= 1.0:
            n = int(math.ceil(blur)) | 1
            kernel = np.zeros((1, n), np.float32)
            kernel[0, (n - int(round(blur))) // 2:(n + int(round(blur))) // 2 + 1] = 1.0
            image = cv2.filter2D(image, -1, kernel / kernel.sum())
        return RowFrame(index, self.stamp_ns(self.frame_times[index]), image, instances, pose,
                        self.depth_image(pose) if depth else None)

    def depth_image(self, pose):
        """Return the float32 H×W depth image (metres) of the camera at ``pose``, 0 = no depth.

        Pixel (row v, column u) is the optical-frame z of the point where its ray (through the
        pixel's centre, ``K^-1 (u, v, 1)``: z = 1) meets the canopy plane y = camera_range, for
        points from ``CANOPY_BOTTOM`` to the canopy's top (``CANOPY_BOTTOM + 2 TILE_HEIGHT``);
        0 above and below (sky, ground) and for rays that do not meet the plane ahead.
        """
        c = self.config
        u, v = np.meshgrid(np.arange(c.image_width, dtype=np.float64),
                           np.arange(c.image_height, dtype=np.float64))
        pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
        directions = pixels @ (pose.rotation @ np.linalg.inv(c.camera_matrix())).T
        _, cy, cz = pose.translation
        with np.errstate(divide='ignore', invalid='ignore'):
            depth = (c.camera_range - cy) / directions[..., 1]   # the ray's z is 1: optical z
        z = cz + depth * directions[..., 2]
        valid = (np.isfinite(depth) & (depth > 0) & (z >= CANOPY_BOTTOM)
                 & (z <= CANOPY_BOTTOM + 2 * TILE_HEIGHT))
        return np.where(valid, depth, 0.0).astype(np.float32)

    def _canvas_homography(self, pose):
        """Return the canvas crop and the homography from frame pixels to crop pixels."""
        c = self.config
        rays = pose.rotation @ np.linalg.inv(c.camera_matrix())   # pixel -> map direction
        cx, cy, cz = pose.translation
        depth = c.camera_range - cy
        # A pixel's ray meets the plane y = camera_range at
        # (cx + depth dx / dy, cz + depth dz / dy): projective in the pixel.
        plane = np.array([[depth, cx, 0.0], [0.0, cz, depth], [0.0, 1.0, 0.0]])
        to_metres = plane @ rays   # rows: x * w, z * w, w  with  w = dy (see the columns)
        x0 = self._column_of(cx - c.view_width / 2 - 0.3)
        x1 = self._column_of(cx + c.view_width / 2 + 0.3)
        x0, x1 = max(0, x0), min(self.canvas.shape[1], x1)
        to_pixels = np.array([[1 / self.pixel, 0.0, -(self.x_min / self.pixel) - 0.5 - x0],
                              [0.0, -1 / self.pixel, SKY_TOP / self.pixel - 0.5],
                              [0.0, 0.0, 1.0]])
        return (slice(None), slice(x0, x1)), to_pixels @ to_metres

    # ----------------------------------------------------------------- truth
    def _visible_in_frames(self):
        c = self.config
        xs = self.true_base_x(self.frame_times)
        half = c.view_width / 2
        bx = self.blossom_xyz[:, 0]
        inside = np.zeros(len(bx), bool)
        for x in xs:
            inside |= np.abs(bx - x) < half
        z = self.blossom_xyz[:, 2]
        inside &= np.abs(z - c.camera_height) < (c.image_height / 2) * self.pixel
        self.visible = self.unoccluded & inside

    def truth_per_tree(self):
        """Return ``(flowers, visible_flowers)`` per tree, int arrays in tree order."""
        n = int(self.config.trees)
        on_tree = self.blossom_tree >= 0
        return (np.bincount(self.blossom_tree[on_tree], minlength=n),
                np.bincount(self.blossom_tree[on_tree & self.visible], minlength=n))


def frame_detections(instances, min_area=30):
    """Return the ideal detections of a frame's instance image.

    Each blossom with at least ``min_area`` pixels in the frame gives one detection:
    ``(blossom id, area, centroid (row, col), bbox (y0, x0, y1, x1) half-open)``, as the
    segmenter's counted flowers, in blossom-id order.
    """
    ids = np.unique(instances)
    ids = ids[ids > 0]
    if len(ids) == 0:
        return []
    lookup = np.zeros(int(ids.max()) + 1, np.int32)
    lookup[ids] = np.arange(1, len(ids) + 1)
    labels = lookup[instances]
    index = np.arange(1, len(ids) + 1)
    areas = ndimage.sum_labels(np.ones_like(labels), labels, index)
    centroids = ndimage.center_of_mass(np.ones_like(labels), labels, index)
    boxes = ndimage.find_objects(labels)
    out = []
    for blossom, area, centroid, box in zip(ids, areas, centroids, boxes):
        if area >= min_area:
            out.append((int(blossom) - 1, int(area), centroid,
                        (box[0].start, box[1].start, box[0].stop, box[1].stop)))
    return out
