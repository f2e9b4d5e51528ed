"""Synthetic orchard scenes: determinism, labels, coverage, scaling, layouts, HSV calibration."""

import cv2
from flower_seg_ros.core.synthetic import (
    FLOWER_MASK_CLASSES, load_layout_mask, NATIVE_SHAPE, render_scene, SCENE_CLASSES, SPECIES,
    usda_mask_paths)
from flower_seg_ros.core.synthetic.hsv_stats import hsv_statistics, set_statistics, STAT_NAMES
from flower_seg_ros.core.synthetic.profiles import TABLE2, TABLE3
import numpy as np
import pytest

SMALL = {'AppleA': (216, 324), 'AppleB': (190, 338), 'Peach': (190, 338), 'Pear': (190, 338)}


def test_contract_constants():
    assert SCENE_CLASSES == ('sky', 'leaf', 'branch', 'ground', 'panel', 'flower', 'bud')
    assert SPECIES == ('AppleA', 'AppleB', 'Peach', 'Pear')
    assert NATIVE_SHAPE['AppleA'] == (3456, 5184)
    assert all(NATIVE_SHAPE[s] == (1520, 2704) for s in ('AppleB', 'Peach', 'Pear'))


def test_deterministic_per_seed():
    a = render_scene('AppleA', 5, (120, 180))
    b = render_scene('AppleA', 5, (120, 180))
    c = render_scene('AppleA', 6, (120, 180))
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.flower_mask, b.flower_mask)
    assert np.abs(a.image.astype(int) - c.image.astype(int)).mean() > 5


@pytest.mark.parametrize('species', SPECIES)
def test_labels_and_mask_consistent(species):
    shape = SMALL[species]
    scene = render_scene(species, 1, shape)
    assert scene.image.shape == shape + (3,) and scene.image.dtype == np.uint8
    assert scene.labels.shape == shape and scene.labels.dtype == np.uint8
    assert scene.flower_mask.shape == shape and scene.flower_mask.dtype == bool
    assert scene.labels.max() < len(SCENE_CLASSES)
    np.testing.assert_array_equal(scene.flower_mask, np.isin(scene.labels, FLOWER_MASK_CLASSES))
    present = set(np.unique(scene.labels).tolist())
    assert SCENE_CLASSES.index('leaf') in present
    assert SCENE_CLASSES.index('flower') in present
    if species == 'AppleB':
        # The background panel fills most of an AppleB frame.
        assert (scene.labels == SCENE_CLASSES.index('panel')).mean() > 0.5
    else:
        assert SCENE_CLASSES.index('panel') not in present


def test_native_shape_default():
    scene = render_scene('Pear', 0)
    assert scene.image.shape == (1520, 2704, 3)


def test_coverage_plausible():
    # Paper: AppleA flowers cover 2.5 % of the image on average.
    cover = [render_scene('AppleA', s, SMALL['AppleA']).flower_mask.mean() for s in range(6)]
    assert all(0.003 < c < 0.08 for c in cover), cover
    assert 0.012 < np.mean(cover) < 0.045, cover


def test_smaller_shape_is_same_scene_scaled():
    big = render_scene('AppleA', 3, (432, 648))
    small = render_scene('AppleA', 3, (216, 324))
    down = cv2.resize(big.flower_mask.astype(np.float32), (324, 216),
                      interpolation=cv2.INTER_AREA) > 0.5
    inter = np.logical_and(down, small.flower_mask).sum()
    union = np.logical_or(down, small.flower_mask).sum()
    assert union > 0 and inter / union > 0.6
    assert abs(big.flower_mask.mean() - small.flower_mask.mean()) < 0.3 * big.flower_mask.mean()
    # Same colours too: the downscaled image is close to the small render.
    img = cv2.resize(big.image, (324, 216), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(img - small.image).mean() < 20


def test_layout_from_mask_places_flowers_there():
    mask = np.zeros((300, 450), bool)
    cv2.circle(mask.view(np.uint8), (100, 80), 30, 1, -1)
    cv2.circle(mask.view(np.uint8), (350, 220), 22, 1, -1)
    scene = render_scene('AppleA', 2, (300, 450), layout_mask=mask)
    flowers = scene.labels == SCENE_CLASSES.index('flower')
    near = cv2.dilate(mask.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    assert flowers.sum() > 0.4 * mask.sum()
    assert flowers[near].sum() / flowers.sum() > 0.97
    assert flowers[60:100, 80:120].mean() > 0.3      # inside the first disc
    assert flowers[205:235, 335:365].mean() > 0.3    # inside the second one


def test_layout_from_real_usda_mask():
    try:
        paths = usda_mask_paths()
    except ValueError:
        pytest.skip('shared USDA masks not available')
    mask = load_layout_mask(paths[0])
    shape = (216, 324)
    scene = render_scene('AppleA', 0, shape, layout_mask=mask)
    small = cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]),
                       interpolation=cv2.INTER_AREA) > 0
    near = cv2.dilate(small.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    flowers = scene.labels == SCENE_CLASSES.index('flower')
    assert flowers.sum() > 0.3 * small.sum()
    assert flowers[near].sum() / flowers.sum() > 0.9
    n, comp = cv2.connectedComponents(small.astype(np.uint8))
    hit = [flowers[comp == k].any() for k in range(1, n)]
    assert np.mean(hit) > 0.8


def test_bad_input():
    with pytest.raises(ValueError, match='^species'):
        render_scene('Cherry', 0, (64, 64))
    with pytest.raises(ValueError, match='^seed'):
        render_scene('AppleA', -1, (64, 64))
    with pytest.raises(ValueError, match='^shape'):
        render_scene('AppleA', 0, (8, 64))
    with pytest.raises(ValueError, match='^layout_mask'):
        render_scene('AppleA', 0, (64, 64), layout_mask=np.full((10, 10), 7, np.uint8))
    with pytest.raises(ValueError, match='^root'):
        usda_mask_paths('/nonexistent/folder')


def test_render_steps_import_one_way():
    # render wires describe, draw and camera, which share only primitives (and the data
    # modules): none of them imports render or one of its siblings.
    import ast
    from pathlib import Path

    from flower_seg_ros.core import synthetic
    package = 'flower_seg_ros.core.synthetic'
    folder = Path(synthetic.__file__).parent
    steps = {'primitives', 'describe', 'draw', 'camera', 'render'}
    allowed = {'primitives': set(), 'describe': {'primitives'}, 'draw': {'primitives'},
               'camera': {'primitives'}}
    for name, siblings in allowed.items():
        imported = set()
        for node in ast.walk(ast.parse((folder / f'{name}.py').read_text())):
            module = getattr(node, 'module', None) or ''
            if isinstance(node, ast.ImportFrom) and module == package:
                imported.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and module.startswith(package + '.'):
                imported.add(module[len(package) + 1:])
            elif isinstance(node, ast.Import):
                imported.update(a.name[len(package) + 1:] for a in node.names
                                if a.name.startswith(package + '.'))
        assert imported & steps <= siblings, name
    # The split keeps every public name where users import it from.
    from flower_seg_ros.core.synthetic import render
    for public in ('BRANCH', 'BUD', 'FLOWER', 'FLOWER_MASK_CLASSES', 'gaussian_blur', 'GROUND',
                   'hsv_to_rgb', 'jpeg_params', 'LEAF', 'PANEL', 'render_scene', 'Scene',
                   'SCENE_CLASSES', 'SKY'):
        assert hasattr(render, public), public


def test_hsv_statistics_known_values():
    pixels = np.array([[0, 0, 0], [90, 50, 50], [180, 100, 100], [270, 100, 100]], float)
    mu_h, iqr_h, mu_s, iqr_s, mu_v, iqr_v = hsv_statistics(pixels)
    assert mu_h == pytest.approx(135.0) and iqr_h == pytest.approx(135.0)
    assert mu_s == pytest.approx(62.5) and iqr_v == pytest.approx(62.5)


def test_synth_tool_writes_dataset(tmp_path):
    import argparse

    from flower_seg_ros.tools import synth
    out = tmp_path / 'set'
    parser = argparse.ArgumentParser()
    synth.add_arguments(parser)
    args = parser.parse_args(['--species', 'AppleA', '--split', 'val', '--count', '2',
                              '--seed', '4', '--shape', '96', '144', '-o', str(out)])
    rc = synth.run(args)
    assert rc == 0
    names = sorted(p.stem for p in (out / 'images').glob('*.jpg'))
    assert names == ['AppleA_val_00000', 'AppleA_val_00001']
    for name in names:
        image = cv2.imread(str(out / 'images' / f'{name}.jpg'))
        mask = cv2.imread(str(out / 'masks' / f'{name}.png'), cv2.IMREAD_UNCHANGED)
        labels = cv2.imread(str(out / 'labels' / f'{name}.png'), cv2.IMREAD_UNCHANGED)
        assert image.shape == (96, 144, 3) and mask.shape == labels.shape == (96, 144)
        assert set(np.unique(mask).tolist()) <= {0, 255}
        np.testing.assert_array_equal(mask > 0, np.isin(labels, FLOWER_MASK_CLASSES))
    # Same as rendering directly (val seeds are offset by 1,000,000).
    scene = render_scene('AppleA', 1_000_004, (96, 144))
    mask = cv2.imread(str(out / 'masks' / 'AppleA_val_00000.png'), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(mask > 0, scene.flower_mask)


# HSV calibration against the paper's Tables 2 (images) and 3 (flowers). Statistics are the
# pooled linear ones of hsv_stats (hue in degrees, S and V in percent) over three scenes per
# species, rendered at the network scale of each dataset (AppleA 0.25 -> 864×1296, the GoPro
# sets 0.5 -> 760×1352). Tolerances are absolute, in the table's units, in the order
# (mu_H, IQR_H, mu_S, IQR_S, mu_V, IQR_V). Hue gets the widest ones: most pixels of these
# scenes are nearly grey (flowers 6-8 % saturation, overcast frames 12-16 %), where the hue
# angle is set by noise and wraps at 0/360, so three scenes already move it by tens of
# degrees; S and V are tight.
CALIBRATION_SHAPE = {'AppleA': (864, 1296), 'AppleB': (760, 1352), 'Peach': (760, 1352),
                     'Pear': (760, 1352)}
IMAGE_TOLERANCE = (30.0, 90.0, 10.0, 20.0, 8.0, 12.0)
FLOWER_TOLERANCE = (35.0, 70.0, 7.0, 8.0, 8.0, 10.0)


@pytest.fixture(scope='module')
def calibration_stats():
    return {sp: set_statistics([render_scene(sp, seed, CALIBRATION_SHAPE[sp])
                                for seed in range(3)]) for sp in SPECIES}


@pytest.mark.parametrize('species', SPECIES)
def test_hsv_calibration_matches_tables(calibration_stats, species):
    image_stats, flower_stats = calibration_stats[species]
    for level, target, got, tol in (('image', TABLE2[species], image_stats, IMAGE_TOLERANCE),
                                    ('flower', TABLE3[species], flower_stats,
                                     FLOWER_TOLERANCE)):
        for name, t, g, d in zip(STAT_NAMES, target, got, tol):
            assert abs(g - t) <= d, f'{species} {level} {name}: paper {t}, synthetic {g:.1f}'


def test_hsv_calibration_species_contrasts(calibration_stats):
    # The qualitative facts of Section IV-A: peach flowers pink, more saturated and darker
    # than apple blossoms; AppleB flowers brighter; overcast sets dull; AppleB frames blue.
    apple_a_img, apple_a = calibration_stats['AppleA']
    apple_b_img, apple_b = calibration_stats['AppleB']
    _, peach = calibration_stats['Peach']
    assert 300.0 < peach[0] < 345.0 and peach[1] < 60.0
    assert peach[2] > apple_a[2] + 8.0 and peach[4] < apple_a[4] - 15.0
    assert apple_b[4] > apple_a[4]
    assert apple_b_img[0] > 190.0 and apple_b_img[2] > 70.0
    for sp in ('Peach', 'Pear'):
        image_stats = calibration_stats[sp][0]
        assert image_stats[2] < apple_a_img[2] - 10.0 and image_stats[4] < apple_a_img[4]


def test_bundled_samples():
    from flower_seg_ros.tools.synth import SAMPLES_DIR
    frames = sorted(SAMPLES_DIR.glob('appleb_sample_?.jpg'))
    assert len(frames) == 3
    for path in frames:
        assert path.stat().st_size < 1.2e6
        image = cv2.imread(str(path))
        assert image.shape == (1520, 2704, 3)
        mask = cv2.imread(str(path.with_name(path.stem + '_mask.png')), cv2.IMREAD_UNCHANGED)
        assert mask.shape == (1520, 2704) and 0.002 < (mask > 0).mean() < 0.15


# The paper's four profiles render bit for bit as before the rendered-only looks (YoungHD)
# were added: sha256 over image and labels bytes of seed 3 at the SMALL shapes, recorded with
# the code of commit 65bf694 (numpy / OpenCV of requirements-dev.txt; a different OpenCV build
# may round anti-aliased edges differently and would need them recorded again).
REFERENCE_SHA256 = {
    'AppleA': '958c1d7d9892010e62db0e5141c71017cee725f7ebd7450bfbd6429d7fd1ff6e',
    'AppleB': '512f83977db8e95b808abef34c2540e94e7d44c2ba56ba71b6f136ab8e055ab2',
    'Peach': '9bc2215a5d1a017b9845544fd14e2ab00a12e37859f965bdacdf77d36cbae76c',
    'Pear': '7fb88d839c812f4a4e33a67512ddcbee6b6744ffdd56cca1ead942c37bf629f6',
}


@pytest.mark.parametrize('species', SPECIES)
def test_paper_profiles_unchanged(species):
    import hashlib

    scene = render_scene(species, 3, SMALL[species])
    digest = hashlib.sha256(scene.image.tobytes() + scene.labels.tobytes()).hexdigest()
    assert digest == REFERENCE_SHA256[species]


YHD_SMALL = (240, 320)       # 1/8 of the phone's 1920×2560


def test_young_hd_is_a_render_profile_not_a_species():
    from flower_seg_ros.core.datasets import USDA_SPECIES
    from flower_seg_ros.core.synthetic import PROFILES, RENDER_PROFILES
    from flower_seg_ros.tools.lib import evaluate_sets

    assert RENDER_PROFILES == SPECIES + ('YoungHD',)
    assert 'YoungHD' in PROFILES and 'YoungHD' not in USDA_SPECIES
    assert NATIVE_SHAPE['YoungHD'] == (1920, 2560)
    # Evaluated only on request; its validation seeds follow the four sets'.
    assert list(evaluate_sets.SET_SIZES) == list(SPECIES)
    sets = evaluate_sets.synthetic_sets(['YoungHD'], images=2, resolution_scale=0.05)
    assert [item.seed for item in sets[0].items] == [evaluate_sets.VAL_SEED_BASE + 4000 + i
                                                     for i in range(2)]
    assert sets[0].network_scale == pytest.approx(0.75 / 0.05)


@pytest.mark.parametrize('seed', [0, 5])     # seed 5 is overcast
def test_young_hd_exact_ground_truth(seed):
    scene = render_scene('YoungHD', seed, YHD_SMALL)
    assert scene.image.shape == YHD_SMALL + (3,)
    np.testing.assert_array_equal(scene.flower_mask, np.isin(scene.labels, FLOWER_MASK_CLASSES))
    present = set(np.unique(scene.labels).tolist())
    for name in ('sky', 'leaf', 'branch', 'ground', 'flower', 'bud'):
        assert SCENE_CLASSES.index(name) in present, name
    assert SCENE_CLASSES.index('panel') not in present
    # Sky at the top, the grass alley at the bottom.
    assert (scene.labels[:YHD_SMALL[0] // 8] == SCENE_CLASSES.index('sky')).mean() > 0.5
    assert (scene.labels[-YHD_SMALL[0] // 8:] == SCENE_CLASSES.index('ground')).mean() > 0.5
    assert 0.002 < scene.flower_mask.mean() < 0.05


def test_young_hd_sunny_and_overcast():
    from flower_seg_ros.core.synthetic.profiles import PROFILES, scene_profile

    prof = PROFILES['YoungHD']
    sunny = [scene_profile(np.random.default_rng(s), prof).sunny for s in range(40)]
    assert 5 < sum(sunny) < 35
    # Profiles without an overcast share draw nothing.
    rng = np.random.default_rng(0)
    assert scene_profile(rng, PROFILES['AppleA']) is PROFILES['AppleA']
    assert rng.random() == np.random.default_rng(0).random()


def test_young_hd_blossom_sizes():
    # Blossoms 15-40 px across at native size (10-30 px at 0.75), rendered here at 0.5.
    from flower_seg_ros.core.blossom_recall import describe_blossoms

    scale = 0.5
    diameters, visible = [], []
    for seed in (1, 2):
        scene = render_scene('YoungHD', seed, (960, 1280))
        n = scene.meta['n_flowers']
        diameters.append(2.0 * scene.meta['blossoms'][:n, 2] / scale)
        visible += [b['diameter'] / scale for b in describe_blossoms(
            scene.flower_mask, scene.flower_mask, scene.image)]
    d = np.concatenate(diameters)
    assert 15.0 < np.percentile(d, 10) and np.percentile(d, 90) < 45.0
    assert 20.0 < np.median(d) < 35.0
    # Visible blossoms (components: buds, partly hidden flowers, touching clusters).
    assert 10.0 < np.median(visible) < 40.0


def test_young_hd_hail_net_is_never_labelled(monkeypatch):
    # The same scene without its hail net: the image changes in the sky, no label does.
    from flower_seg_ros.core.synthetic import render as render_module

    with_net = render_scene('YoungHD', 1, YHD_SMALL)
    describe = render_module.describe_scene

    def without_net(*args):
        desc = describe(*args)
        assert 'hail_net' in desc
        del desc['hail_net']
        return desc
    monkeypatch.setattr(render_module, 'describe_scene', without_net)
    bare = render_scene('YoungHD', 1, YHD_SMALL)
    np.testing.assert_array_equal(with_net.labels, bare.labels)
    np.testing.assert_array_equal(with_net.flower_mask, bare.flower_mask)
    diff = np.abs(with_net.image.astype(int) - bare.image.astype(int)).max(axis=2) > 12
    assert diff.mean() > 0.01
    # Where the net shows, the scene is sky (the camera's blur spreads it a pixel or two).
    near_sky = cv2.dilate((with_net.labels == SCENE_CLASSES.index('sky')).astype(np.uint8),
                          np.ones((5, 5), np.uint8)) > 0
    assert diff[~near_sky].mean() < 0.01


def test_young_hd_deterministic_per_seed():
    a = render_scene('YoungHD', 7, YHD_SMALL)
    b = render_scene('YoungHD', 7, YHD_SMALL)
    c = render_scene('YoungHD', 8, YHD_SMALL)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.meta['blossoms'], b.meta['blossoms'])
    assert np.abs(a.image.astype(int) - c.image.astype(int)).mean() > 5


def test_synth_tool_young_hd(tmp_path):
    import argparse

    from flower_seg_ros.tools import synth
    parser = argparse.ArgumentParser()
    synth.add_arguments(parser)
    args = parser.parse_args(['--species', 'YoungHD', '--split', 'val', '--count', '1',
                              '--shape', '120', '160', '-o', str(tmp_path)])
    assert synth.run(args) == 0
    mask = cv2.imread(str(tmp_path / 'masks' / 'YoungHD_val_00000.png'), cv2.IMREAD_UNCHANGED)
    scene = render_scene('YoungHD', 1_000_000, (120, 160))
    np.testing.assert_array_equal(mask > 0, scene.flower_mask)
