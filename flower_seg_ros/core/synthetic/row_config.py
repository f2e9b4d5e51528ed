"""The configuration of a simulated row drive (:mod:`.row`), importable without numpy.

``flower-seg simulate-row`` builds its options from these defaults without loading the
renderer.
"""

from dataclasses import dataclass, fields
import math


@dataclass(frozen=True)
class RowDriveConfig:
    """The row, the drive and the camera."""

    trees: int = 20
    tree_spacing: float = 1.5      # m between trunks
    speed: float = 1.4             # m/s
    rate: float = 2.0              # frames per second
    camera_range: float = 1.5      # m from the camera to the canopy plane
    camera_height: float = 1.5     # m above the ground
    image_width: int = 1920
    image_height: int = 1440
    hfov_deg: float = 90.0
    species: str = 'AppleA'
    odometry_noise: float = 0.002  # m of random-walk error per metre driven
    odometry_drift: float = 0.0    # scale error of the odometry (0.01 = 1 % long)
    wobble_deg: float = 0.2        # sd of the camera's attitude jitter, unknown to the odometry
    exposure: float = 0.004        # s
    tf_rate: float = 20.0          # odometry samples per second
    seed: int = 0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'species':
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'{f.name}: expected a number, got {value!r}')
        positive = ('tree_spacing', 'speed', 'rate', 'camera_range', 'camera_height',
                    'tf_rate')
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f'{name}: expected > 0, got {getattr(self, name)!r}')
        for name, low in (('trees', 1), ('image_width', 64), ('image_height', 64),
                          ('seed', 0)):
            value = getattr(self, name)
            if value != int(value) or value < low:
                raise ValueError(f'{name}: expected an integer >= {low}, got {value!r}')
        if not 10 <= self.hfov_deg <= 150:
            raise ValueError(f'hfov_deg: expected 10-150, got {self.hfov_deg!r}')
        if self.odometry_drift <= -1:   # a scale error: -0.01 = 1 % short
            raise ValueError(f'odometry_drift: expected > -1, got {self.odometry_drift!r}')
        for name in ('odometry_noise', 'wobble_deg', 'exposure'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name}: expected >= 0, got {getattr(self, name)!r}')

    @property
    def focal(self):
        """Focal length in pixels (square pixels)."""
        return self.image_width / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def view_width(self):
        """Metres of canopy one frame spans across."""
        return self.image_width * self.camera_range / self.focal

    def camera_matrix(self):
        """Return the 3×3 intrinsic matrix K (pixel centres at integer coordinates)."""
        import numpy as np
        return np.array([[self.focal, 0.0, (self.image_width - 1) / 2.0],
                         [0.0, self.focal, (self.image_height - 1) / 2.0],
                         [0.0, 0.0, 1.0]])
