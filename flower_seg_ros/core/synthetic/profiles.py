"""Species profiles: what a scene of each dataset looks like (Tables 1-3 of the paper).

Sizes are in native pixels of the species' camera (``NATIVE_SHAPE``); colours are HSV with
hue in degrees [0, 360) and saturation / value in [0, 1]; ranges are ``(lo, hi)``, sampled
uniformly. The colour parameters were tuned so that rendered sets reproduce the image-level
(Table 2) and flower-level (Table 3) HSV means and interquartile ranges (measured as described
in :mod:`.hsv_stats`); ``TABLE2`` / ``TABLE3`` hold the paper's numbers for the tests and the
calibration report (``flower-seg synth --calibrate N``).

What the tables say about the scenes, and how the profiles follow:

- AppleA (sunny, hand-held, Canon 5184×3456): mostly yellow-green sunlit foliage (image hue
  74.6), a little sky and ground; white blossoms whose hue is spread over the whole circle
  (IQR 205.5) with low saturation (6.3 %): warm (stamens, cream), cool (shadow, sky light) and
  pink-tinged whites.
- AppleB (sunny, vehicle with a background panel, GoPro 2704×1520): the blue panel fills most
  of the frame (image hue 219.6, IQR only 21.1, saturation 88.6 %); the flowers are brighter
  (value 86.7 %) and warm (hue 56.3); many buds.
- Peach (overcast, GoPro): dull, low-saturation frames (11.8 %) with bright grey sky and dark
  reddish bark and soil (value IQR 46.6, hue spread 199.9); few leaves at bloom; pink flowers
  (hue 325.2) that are darker (50.2 %) and more saturated (21.2 %).
- Pear (overcast, GoPro): cluttered grey branches and dull green ground, little sky (value
  42.4, IQR 20.8); white flowers with a cool cast (hue 215.4) and red-purple anthers.

Besides the paper's four sets (``SPECIES``, the training and Table 4 sets), ``RENDER_PROFILES``
holds looks that are rendered only, with no paper table behind them:

- YoungHD (young high-density apple, phone camera 2560×1920, sunlit or overcast): one to three
  slender central leaders about a metre apart, spanning the frame, with short laterals;
  pinkish-white blossoms (15-40 px across at native size) clustered on spurs along leader and
  laterals, pink king blooms and balloon buds; posts and trellis wires; a grass alley with
  dandelions at the bottom, rows behind, bright sky with a dark hail net over it. Not tuned to
  any measured statistics: a look described from photographs, not calibrated to them.
"""

from dataclasses import dataclass, replace

SPECIES = ('AppleA', 'AppleB', 'Peach', 'Pear')
# Every profile render_scene knows: the paper's four first (their index keeps each scene's
# random streams), then the rendered-only looks.
RENDER_PROFILES = SPECIES + ('YoungHD',)

NATIVE_SHAPE = {
    'AppleA': (3456, 5184),
    'AppleB': (1520, 2704),
    'Peach': (1520, 2704),
    'Pear': (1520, 2704),
    'YoungHD': (1920, 2560),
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

    Hue mixtures are tuples of ``(weight, hue_deg, hue_spread_deg)``.
    """

    name: str
    sunny: bool
    panel: bool
    # --- flowers -------------------------------------------------------------------------
    flower_radius: float = 52.0             # median open-flower radius, native px
    flower_radius_sigma: float = 0.45       # log-normal spread of the radius
    coverage: tuple = (0.008, 0.07)         # visible-flower fraction, log-uniform (mean 2.9 %)
    visible_fraction: float = 0.25          # visible share of the drawn disc area (measured)
    cluster_size: tuple = (2, 6)            # flowers per cluster, inclusive
    bud_fraction: float = 0.15              # buds per open flower
    petal_hues: tuple = ((0.45, 40.0, 20.0), (0.25, 215.0, 30.0), (0.3, 345.0, 20.0))
    petal_sat: tuple = (0.0, 0.07)          # skewed: lo + (hi - lo) * u^2
    petal_val: tuple = (0.9, 1.0)
    pink_prob: float = 0.35                 # share of flowers with pink-tinged petals
    pink_amount: tuple = (0.1, 0.3)
    flower_light: float = 0.6               # brightness of flowers in the darkest light
    petal_shading: float = 0.12             # brightness change across petals (light side)
    shade_tint: float = 0.25                # sky-blue tint of flowers in shadow (sunny)
    aged_fraction: float = 0.04             # browning flowers (some petals tan)
    inner_tint: float = 0.15                # centre colour bleeding into the petal bases
    centre_hue: float = 62.0                # flower centre (receptacle)
    centre_scale: tuple = (0.1, 0.16)       # centre disc radius, fraction of r
    stamen_hue: float = 50.0                # anthers
    stamen_sat: float = 0.35
    centre_sat: float = 0.25
    stamen_count: int = 7
    bud_hue: tuple = (345.0, 10.0)          # (hue, spread)
    bud_sat: tuple = (0.25, 0.55)
    bud_val: tuple = (0.65, 0.9)
    petal_shape: tuple = (0.50, 0.40)       # (radial, tangential) petal half-axes / r
    # --- tree ----------------------------------------------------------------------------
    leaf_cover: float = 1.6                 # total leaf area / image area (before overlaps)
    canopy_bias: float = 0.6                # density field offset (higher: fuller canopy)
    free_leaves: float = 0.4                # share of leaves not attached to spurs/flowers
    leaf_length: float = 210.0              # median leaf length, native px
    leaf_hue: tuple = (46.0, 96.0)          # uniform range (shadowed leaves shift bluer)
    leaf_sat: tuple = (0.2, 0.75)
    leaf_val: tuple = (0.55, 1.0)
    shadow_fraction: float = 0.25           # fraction of leaves in shadow
    shadow_gain: float = 0.42               # brightness of shadowed leaves
    shadow_hue: float = 25.0                # hue shift of shadowed leaves (bluer)
    specular_fraction: float = 0.18         # fraction of leaves with a bright reflection
    trunk_count: tuple = (1, 2)
    branch_count: tuple = (3, 6)            # main branches
    twig_count: tuple = (2, 5)              # thin side shoots per main branch
    branch_width: float = 42.0              # main branch width, native px
    branch_hue: tuple = (30.0, 10.0)
    branch_sat: tuple = (0.2, 0.4)
    branch_val: tuple = (0.25, 0.5)
    tree_form: str = 'bush'                 # 'bush' or 'leader' (slender central leaders)
    spur_share: float = 0.85                # share of flower clusters placed on spurs
    wires: bool = True                      # trellis wires
    wire_count: tuple = (0, 2)              # wires per frame, inclusive
    posts: tuple = (0, 0)                   # trellis posts per frame, inclusive
    post_width: float = 40.0                # median post width, native px
    front_leaves: float = 2.0               # mean number of big defocused leaves at the lens
    # --- background ----------------------------------------------------------------------
    horizon: tuple = (0.45, 0.8)            # horizon height as image fraction from top
    far_band: tuple = (0.4, 0.65)           # far rows height, image fraction
    sky_hue: float = 210.0
    sky_sat: tuple = (0.2, 0.45)
    sky_val: tuple = (0.8, 0.97)
    clouds: tuple = (0.0, 0.7)
    far_hue: tuple = (70.0, 12.0)
    far_sat: tuple = (0.25, 0.5)
    far_val: tuple = (0.35, 0.6)
    far_blossoms: bool = True               # far rows in bloom (blurred white specks)
    fallen_petals: int = 120                # up to this many fallen petals on the ground
    dandelions: int = 0                     # up to this many yellow flower heads in the grass
    hail_net: float = 0.0                   # opacity of a dark hail net over the sky (0: none)
    hail_net_spacing: tuple = (14.0, 40.0)  # mesh spacing, native px
    ground_hues: tuple = ((0.5, 42.0, 10.0), (0.5, 30.0, 8.0))
    ground_sat: tuple = (0.2, 0.4)
    ground2_hues: tuple = ((1.0, 70.0, 12.0),)   # second cover (grass patches)
    ground2_sat: tuple = (0.3, 0.5)
    ground_mix: tuple = (-1.0, 1.0)         # share of the second cover (offset of a field)
    ground_val: tuple = (0.4, 0.65)
    panel_hue: float = 229.0
    panel_sat: tuple = (1.0, 1.15)          # before clipping: most of the panel saturates
    panel_sat_spread: tuple = (0.1, 0.3)
    panel_hue_spread: tuple = (4.0, 12.0)
    panel_val: tuple = (0.42, 0.52)
    panel_cover: tuple = (-0.05, 0.03, 0.97, 1.05)   # top lo/hi, bottom lo/hi
    panel_gradient: float = 0.2             # largest brightness slope across the panel
    # --- camera --------------------------------------------------------------------------
    cast: tuple = (1.0, 1.0, 1.0)           # white-balance cast (R, G, B gains)
    saturation_gain: tuple = (0.85, 1.05)   # global saturation multiplier
    sat_variation: float = 0.3              # log-std of a smooth saturation field
    gamma: tuple = (0.9, 1.1)               # tone curve exponent
    haze: tuple = (0.0, 0.15)               # veiling glare amount
    noise_sigma: float = 0.012              # sensor noise std at native resolution (0..1)
    blur_sigma: tuple = (0.5, 3.0)          # global defocus, native px
    motion_blur: tuple = (0.0, 6.0)         # motion-blur length, native px
    jpeg_quality: tuple = (80, 95)
    # --- weather -------------------------------------------------------------------------
    overcast_prob: float = 0.0              # share of scenes drawn overcast (sunny profiles)
    overcast: tuple = ()                    # (field, value) pairs of the overcast variant


def scene_profile(rng, prof):
    """Return the profile of one scene: ``prof``, or its overcast variant (``overcast_prob``).

    Profiles with ``overcast_prob == 0`` draw nothing from ``rng``.
    """
    if prof.overcast_prob > 0.0 and rng.random() < prof.overcast_prob:
        return replace(prof, sunny=False, **dict(prof.overcast))
    return prof


APPLE_A = SpeciesProfile(name='AppleA', sunny=True, panel=False)

APPLE_B = replace(
    APPLE_A, name='AppleB', panel=True,
    flower_radius=24.0, flower_radius_sigma=0.4, coverage=(0.01, 0.04), visible_fraction=0.3,
    bud_fraction=0.6, petal_hues=((0.5, 20.0, 5.0), (0.35, 36.0, 8.0), (0.15, 60.0, 10.0)),
    petal_sat=(0.03, 0.08), petal_val=(0.95, 1.0), pink_prob=0.05, shade_tint=0.0,
    flower_light=0.95, centre_hue=50.0, bud_hue=(15.0, 5.0), bud_sat=(0.1, 0.25),
    bud_val=(0.8, 0.95),
    leaf_cover=0.45, canopy_bias=-0.5, leaf_length=90.0, leaf_hue=(60.0, 110.0),
    leaf_sat=(0.35, 0.7), leaf_val=(0.3, 0.7), specular_fraction=0.25, branch_count=(3, 5),
    shadow_fraction=0.5, shadow_hue=110.0, shadow_gain=0.6, free_leaves=0.1,
    twig_count=(2, 4), branch_width=16.0, front_leaves=0.0, horizon=(0.0, 0.08),
    far_blossoms=False,
    panel_hue=232.0, panel_sat=(1.5, 1.7), panel_sat_spread=(0.3, 0.45),
    panel_hue_spread=(6.0, 10.0), panel_val=(0.42, 0.56), panel_cover=(-0.08, 0.0, 1.0, 1.08),
    saturation_gain=(1.1, 1.25), sat_variation=0.0, noise_sigma=0.01, blur_sigma=(0.4, 1.2),
    motion_blur=(0.0, 3.0), jpeg_quality=(75, 92), panel_gradient=0.2)

PEACH = replace(
    APPLE_A, name='Peach', sunny=False,
    flower_radius=20.0, flower_radius_sigma=0.35, coverage=(0.01, 0.04), visible_fraction=0.3,
    cluster_size=(1, 3), bud_fraction=0.5, petal_hues=((1.0, 326.0, 14.0),),
    petal_sat=(0.15, 0.28), petal_val=(0.55, 0.72), pink_prob=0.0, shade_tint=0.0,
    flower_light=0.8, petal_shading=0.05,
    aged_fraction=0.03, inner_tint=0.2, centre_hue=340.0, centre_scale=(0.15, 0.22),
    stamen_hue=345.0, stamen_sat=0.45, stamen_count=8, centre_sat=0.4,
    bud_hue=(332.0, 6.0), bud_sat=(0.35, 0.55), bud_val=(0.35, 0.55), petal_shape=(0.5, 0.38),
    leaf_cover=0.05, canopy_bias=-1.0, leaf_length=60.0, leaf_hue=(65.0, 95.0),
    leaf_sat=(0.2, 0.4), leaf_val=(0.25, 0.45), specular_fraction=0.0, trunk_count=(0, 1),
    branch_count=(5, 9), twig_count=(4, 8), branch_width=12.0, branch_hue=(345.0, 5.0),
    branch_sat=(0.12, 0.3), branch_val=(0.12, 0.3), wires=False, front_leaves=0.1,
    horizon=(0.45, 0.7), far_band=(0.1, 0.25), sky_hue=235.0, sky_sat=(0.05, 0.1),
    sky_val=(0.7, 0.85), clouds=(0.0, 0.25), far_hue=(255.0, 15.0), far_sat=(0.04, 0.12),
    far_val=(0.25, 0.4), ground_hues=((1.0, 325.0, 5.0),), ground_sat=(0.1, 0.2),
    ground_val=(0.2, 0.35), ground2_hues=((1.0, 40.0, 12.0),), ground2_sat=(0.15, 0.35),
    ground_mix=(-0.2, 0.6),
    saturation_gain=(0.8, 1.0), sat_variation=0.5, gamma=(1.0, 1.15), noise_sigma=0.015,
    blur_sigma=(0.4, 1.2), motion_blur=(0.0, 3.0), jpeg_quality=(75, 92))

PEAR = replace(
    APPLE_A, name='Pear', sunny=False,
    flower_radius=22.0, flower_radius_sigma=0.35, coverage=(0.015, 0.05), visible_fraction=0.3,
    cluster_size=(3, 8), bud_fraction=0.2,
    petal_hues=((0.15, 45.0, 25.0), (0.65, 228.0, 18.0), (0.2, 270.0, 15.0)),
    petal_sat=(0.02, 0.09), petal_val=(0.88, 1.0), pink_prob=0.0, shade_tint=0.0,
    flower_light=0.6, petal_shading=0.15,
    aged_fraction=0.03, inner_tint=0.1, centre_hue=70.0, stamen_hue=340.0, stamen_sat=0.55,
    bud_hue=(60.0, 20.0), bud_sat=(0.05, 0.2), bud_val=(0.75, 0.95), petal_shape=(0.48, 0.42),
    leaf_cover=0.25, canopy_bias=0.0, leaf_length=70.0, leaf_hue=(62.0, 95.0),
    leaf_sat=(0.3, 0.6), leaf_val=(0.3, 0.55), specular_fraction=0.0, trunk_count=(0, 1),
    branch_count=(8, 12), twig_count=(4, 8), branch_width=12.0, branch_hue=(215.0, 15.0),
    branch_sat=(0.04, 0.12), branch_val=(0.25, 0.4), wires=False, front_leaves=0.3,
    horizon=(0.2, 0.45), far_band=(0.1, 0.3), sky_hue=210.0, sky_sat=(0.02, 0.08),
    sky_val=(0.6, 0.75), clouds=(0.0, 0.25), far_hue=(215.0, 15.0), far_sat=(0.05, 0.12),
    far_val=(0.35, 0.55), ground_hues=((0.6, 30.0, 6.0), (0.4, 22.0, 4.0)),
    ground_sat=(0.08, 0.2), ground_val=(0.3, 0.6), ground2_hues=((1.0, 60.0, 10.0),),
    ground2_sat=(0.2, 0.4), ground_mix=(-1.5, -0.3),
    saturation_gain=(0.85, 1.0), sat_variation=0.5, gamma=(0.95, 1.05), noise_sigma=0.015,
    blur_sigma=(0.4, 1.2), motion_blur=(0.0, 3.0), jpeg_quality=(75, 92))

YOUNG_HD = replace(
    APPLE_A, name='YoungHD',
    # Blossoms 15-40 px across at 2560×1920 (r = radius of the petal tips), clustered on the
    # spurs of leader and laterals; pinkish white, a share of pink king blooms, pink buds.
    flower_radius=14.0, flower_radius_sigma=0.3, coverage=(0.004, 0.025), visible_fraction=0.3,
    cluster_size=(3, 6), bud_fraction=0.35, spur_share=0.97,
    petal_hues=((0.6, 350.0, 12.0), (0.25, 20.0, 10.0), (0.15, 45.0, 10.0)),
    petal_sat=(0.02, 0.12), petal_val=(0.9, 1.0), pink_prob=0.45, pink_amount=(0.15, 0.5),
    shade_tint=0.15, flower_light=0.7, aged_fraction=0.01, centre_hue=58.0,
    bud_hue=(342.0, 8.0), bud_sat=(0.3, 0.6), bud_val=(0.7, 0.95),
    # Young trees at bloom: slender leaders with short laterals, small new leaves.
    tree_form='leader', trunk_count=(1, 3), branch_count=(5, 10), twig_count=(0, 1),
    branch_width=14.0, branch_hue=(28.0, 8.0), branch_sat=(0.2, 0.4), branch_val=(0.22, 0.4),
    leaf_cover=0.22, canopy_bias=-1.0, free_leaves=0.0, leaf_length=42.0,
    leaf_hue=(62.0, 100.0), leaf_sat=(0.4, 0.75), leaf_val=(0.45, 0.85), specular_fraction=0.1,
    front_leaves=0.15, wire_count=(2, 4), posts=(1, 2), post_width=40.0,
    # Rows behind, a grass alley with dandelions, bright sky under a hail net.
    horizon=(0.6, 0.8), far_band=(0.12, 0.3), sky_hue=212.0, sky_sat=(0.1, 0.35),
    sky_val=(0.88, 1.0), clouds=(0.0, 0.6), far_hue=(85.0, 12.0), far_sat=(0.2, 0.4),
    far_val=(0.35, 0.6), fallen_petals=40, dandelions=150, hail_net=0.75,
    ground_hues=((1.0, 88.0, 10.0),), ground_sat=(0.4, 0.6), ground_val=(0.4, 0.6),
    ground2_hues=((1.0, 76.0, 8.0),), ground2_sat=(0.35, 0.55), ground_mix=(-0.5, 0.5),
    # Phone camera.
    saturation_gain=(0.95, 1.1), sat_variation=0.2, noise_sigma=0.01, blur_sigma=(0.4, 1.5),
    motion_blur=(0.0, 2.0), jpeg_quality=(85, 95),
    overcast_prob=0.4,
    overcast=(('sky_sat', (0.0, 0.06)), ('sky_val', (0.82, 0.97)), ('clouds', (0.3, 0.8)),
              ('flower_light', 0.85), ('petal_val', (0.82, 0.95)), ('shade_tint', 0.0),
              ('leaf_val', (0.35, 0.6)), ('specular_fraction', 0.0),
              ('saturation_gain', (0.85, 1.0)), ('far_val', (0.3, 0.45))))

PROFILES = {p.name: p for p in (APPLE_A, APPLE_B, PEACH, PEAR, YOUNG_HD)}
