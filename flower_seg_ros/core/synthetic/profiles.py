"""Species profiles: what a scene of each dataset looks like (Tables 1-3 of the paper).

Sizes are in native pixels of the species' camera (``NATIVE_SHAPE``); colours are HSV with
hue in degrees [0, 360) and saturation / value in [0, 1]. The colour parameters were tuned so
that rendered sets reproduce the image-level (Table 2) and flower-level (Table 3) HSV means and
interquartile ranges; ``TABLE2`` / ``TABLE3`` hold the paper's numbers for the tests and the
calibration report.
"""

from dataclasses import dataclass

SPECIES = ('AppleA', 'AppleB', 'Peach', 'Pear')

NATIVE_SHAPE = {
    'AppleA': (3456, 5184),
    'AppleB': (1520, 2704),
    'Peach': (1520, 2704),
    'Pear': (1520, 2704),
}

# Paper Table 2 (images) and Table 3 (flowers): (mu_H, IQR_H, mu_S, IQR_S, mu_V, IQR_V),
# hue in degrees, S and V in percent.
TABLE2 = {
    'AppleA': (74.6, 49.3, 32.9, 24.3, 53.7, 30.2),
    'AppleB': (219.6, 21.1, 88.6, 44.3, 47.1, 16.9),
    'Peach': (223.8, 199.9, 11.8, 20.7, 42.3, 46.6),
    'Pear': (85.9, 178.8, 16.4, 23.4, 42.4, 20.8),
}
TABLE3 = {
    'AppleA': (136.6, 205.5, 6.3, 9.8, 77.3, 24.3),
    'AppleB': (56.3, 80.2, 7.5, 9.8, 86.7, 23.1),
    'Peach': (325.2, 26.7, 21.2, 13.3, 50.2, 13.7),
    'Pear': (215.4, 173.2, 5.9, 5.9, 84.7, 22.4),
}


@dataclass(frozen=True)
class SpeciesProfile:
    """Everything species-specific the renderer needs.

    Hue mixtures are tuples of ``(weight, hue_deg, hue_spread_deg)``; ranges are ``(lo, hi)``.
    """

    name: str
    sunny: bool
    panel: bool
    # --- flowers -------------------------------------------------------------------------
    flower_radius: float            # median open-flower radius, native px
    flower_radius_sigma: float      # log-normal spread of the radius
    coverage: tuple                 # target visible-flower fraction of the image (lo, hi)
    cluster_size: tuple             # flowers per cluster (lo, hi) inclusive
    bud_fraction: float             # buds per open flower
    petal_hues: tuple               # hue mixture of the petal tint
    petal_sat: tuple
    petal_val: tuple
    bud_hue: tuple                  # (hue, spread)
    bud_sat: tuple
    bud_val: tuple
    centre_hue: float               # flower centre / stamens
    petal_shape: tuple              # (radial, tangential) petal half-axes, fraction of r
    # --- tree ----------------------------------------------------------------------------
    leaf_cover: float               # total leaf area / image area (before overlaps)
    leaf_length: float              # median leaf length, native px
    leaf_hue: tuple                 # (hue, spread)
    leaf_sat: tuple
    leaf_val: tuple
    shadow_fraction: float          # fraction of leaves in shadow (darker)
    specular_fraction: float        # fraction of leaves with a bright reflection
    branch_count: tuple             # main branches (lo, hi)
    twig_count: tuple               # thin side shoots per main branch (lo, hi)
    branch_width: float             # main branch width, native px
    branch_val: tuple
    branch_hue: float
    branch_sat: tuple
    # --- background ----------------------------------------------------------------------
    horizon: tuple                  # horizon height as image fraction from top (lo, hi)
    sky_hue: float
    sky_sat: tuple
    sky_val: tuple
    far_val: tuple                  # far orchard rows brightness
    ground_hue: float
    ground_sat: tuple
    ground_val: tuple
    panel_hue: float
    panel_sat: tuple
    panel_val: tuple
    # --- camera --------------------------------------------------------------------------
    saturation_gain: tuple          # global saturation multiplier (lo, hi)
    gamma: tuple                    # global tone curve exponent (lo, hi)
    noise_sigma: float              # sensor noise std at native resolution (0..1 units)
    blur_sigma: tuple               # global defocus, native px
    motion_blur: tuple              # motion-blur length, native px
    jpeg_quality: tuple


PROFILES = {
    'AppleA': SpeciesProfile(
        name='AppleA', sunny=True, panel=False,
        flower_radius=52.0, flower_radius_sigma=0.45, coverage=(0.012, 0.045),
        cluster_size=(2, 6), bud_fraction=0.15,
        petal_hues=((0.45, 45.0, 25.0), (0.35, 215.0, 30.0), (0.20, 345.0, 15.0)),
        petal_sat=(0.02, 0.09), petal_val=(0.70, 0.97),
        bud_hue=(345.0, 10.0), bud_sat=(0.25, 0.55), bud_val=(0.65, 0.9),
        centre_hue=62.0, petal_shape=(0.50, 0.40),
        leaf_cover=1.6, leaf_length=210.0, leaf_hue=(85.0, 14.0),
        leaf_sat=(0.35, 0.75), leaf_val=(0.30, 0.75),
        shadow_fraction=0.35, specular_fraction=0.18,
        branch_count=(3, 6), twig_count=(2, 5), branch_width=42.0,
        branch_val=(0.20, 0.45), branch_hue=28.0, branch_sat=(0.2, 0.45),
        horizon=(0.30, 0.65), sky_hue=212.0, sky_sat=(0.25, 0.5), sky_val=(0.80, 0.97),
        far_val=(0.30, 0.55), ground_hue=45.0, ground_sat=(0.25, 0.45), ground_val=(0.35, 0.6),
        panel_hue=220.0, panel_sat=(0.9, 0.98), panel_val=(0.4, 0.5),
        saturation_gain=(0.9, 1.1), gamma=(0.9, 1.1), noise_sigma=0.012,
        blur_sigma=(0.5, 3.0), motion_blur=(0.0, 6.0), jpeg_quality=(80, 95)),
    'AppleB': SpeciesProfile(
        name='AppleB', sunny=True, panel=True,
        flower_radius=24.0, flower_radius_sigma=0.40, coverage=(0.01, 0.04),
        cluster_size=(2, 6), bud_fraction=0.6,
        petal_hues=((0.75, 50.0, 25.0), (0.15, 200.0, 30.0), (0.10, 345.0, 15.0)),
        petal_sat=(0.02, 0.10), petal_val=(0.82, 1.0),
        bud_hue=(348.0, 10.0), bud_sat=(0.3, 0.6), bud_val=(0.7, 0.95),
        centre_hue=58.0, petal_shape=(0.50, 0.40),
        leaf_cover=0.30, leaf_length=90.0, leaf_hue=(88.0, 14.0),
        leaf_sat=(0.4, 0.8), leaf_val=(0.25, 0.7),
        shadow_fraction=0.3, specular_fraction=0.25,
        branch_count=(3, 5), twig_count=(2, 4), branch_width=16.0,
        branch_val=(0.18, 0.4), branch_hue=28.0, branch_sat=(0.2, 0.45),
        horizon=(0.0, 0.08), sky_hue=210.0, sky_sat=(0.3, 0.5), sky_val=(0.8, 0.95),
        far_val=(0.3, 0.5), ground_hue=40.0, ground_sat=(0.3, 0.5), ground_val=(0.35, 0.55),
        panel_hue=221.0, panel_sat=(0.93, 1.0), panel_val=(0.40, 0.50),
        saturation_gain=(0.95, 1.05), gamma=(0.95, 1.05), noise_sigma=0.015,
        blur_sigma=(0.4, 1.2), motion_blur=(0.0, 8.0), jpeg_quality=(75, 92)),
    'Peach': SpeciesProfile(
        name='Peach', sunny=False, panel=False,
        flower_radius=20.0, flower_radius_sigma=0.35, coverage=(0.01, 0.04),
        cluster_size=(1, 3), bud_fraction=0.5,
        petal_hues=((1.0, 326.0, 8.0),), petal_sat=(0.15, 0.30), petal_val=(0.42, 0.62),
        bud_hue=(330.0, 8.0), bud_sat=(0.35, 0.6), bud_val=(0.35, 0.55),
        centre_hue=20.0, petal_shape=(0.50, 0.38),
        leaf_cover=0.05, leaf_length=60.0, leaf_hue=(85.0, 12.0),
        leaf_sat=(0.2, 0.45), leaf_val=(0.2, 0.45),
        shadow_fraction=0.2, specular_fraction=0.0,
        branch_count=(5, 9), twig_count=(4, 8), branch_width=12.0,
        branch_val=(0.10, 0.30), branch_hue=15.0, branch_sat=(0.15, 0.35),
        horizon=(0.45, 0.75), sky_hue=215.0, sky_sat=(0.02, 0.08), sky_val=(0.65, 0.85),
        far_val=(0.2, 0.35), ground_hue=35.0, ground_sat=(0.1, 0.25), ground_val=(0.2, 0.4),
        panel_hue=220.0, panel_sat=(0.9, 0.98), panel_val=(0.4, 0.5),
        saturation_gain=(0.8, 1.0), gamma=(1.0, 1.15), noise_sigma=0.015,
        blur_sigma=(0.4, 1.2), motion_blur=(0.0, 3.0), jpeg_quality=(75, 92)),
    'Pear': SpeciesProfile(
        name='Pear', sunny=False, panel=False,
        flower_radius=22.0, flower_radius_sigma=0.35, coverage=(0.015, 0.05),
        cluster_size=(3, 8), bud_fraction=0.2,
        petal_hues=((0.3, 60.0, 30.0), (0.5, 210.0, 35.0), (0.2, 300.0, 30.0)),
        petal_sat=(0.02, 0.07), petal_val=(0.75, 0.97),
        bud_hue=(60.0, 20.0), bud_sat=(0.05, 0.2), bud_val=(0.75, 0.95),
        centre_hue=330.0, petal_shape=(0.48, 0.42),
        leaf_cover=0.25, leaf_length=70.0, leaf_hue=(80.0, 12.0),
        leaf_sat=(0.25, 0.5), leaf_val=(0.25, 0.5),
        shadow_fraction=0.2, specular_fraction=0.0,
        branch_count=(6, 10), twig_count=(4, 8), branch_width=12.0,
        branch_val=(0.2, 0.38), branch_hue=30.0, branch_sat=(0.08, 0.2),
        horizon=(0.05, 0.25), sky_hue=210.0, sky_sat=(0.02, 0.08), sky_val=(0.6, 0.8),
        far_val=(0.3, 0.45), ground_hue=60.0, ground_sat=(0.1, 0.25), ground_val=(0.3, 0.45),
        panel_hue=220.0, panel_sat=(0.9, 0.98), panel_val=(0.4, 0.5),
        saturation_gain=(0.85, 1.0), gamma=(1.0, 1.1), noise_sigma=0.015,
        blur_sigma=(0.4, 1.2), motion_blur=(0.0, 3.0), jpeg_quality=(75, 92)),
}
