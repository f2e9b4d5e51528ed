"""``flower-seg synth``: write synthetic orchard datasets, the bundled samples, calibration.

Writes ``DIR/images/<name>.jpg`` (JPEG at the scene's camera quality), ``DIR/masks/<name>.png``
(0/255 evaluation ground truth: visible open flowers and buds) and ``DIR/labels/<name>.png``
(class ids over ``SCENE_CLASSES``), plus ``DIR/classes.txt``. Names are
``<species>_<split>_<index>``; train and val seeds never overlap (val adds 1,000,000).
For AppleA training sets, every other scene takes its flower layout from a real USDA mask
(``--layouts mixed``, default for train).
"""

import pathlib

HELP = 'render synthetic orchard scenes (images, flower masks, class labels)'

VAL_SEED_OFFSET = 1_000_000
SAMPLES_DIR = pathlib.Path(__file__).resolve().parents[1] / 'data' / 'samples'
SAMPLE_SEEDS = (11, 23, 37)


def add_arguments(parser):
    from flower_seg_ros.core.synthetic import RENDER_PROFILES
    # The paper's four species, and rendered-only looks such as YoungHD.
    parser.add_argument('--species', choices=RENDER_PROFILES, default='AppleA')
    parser.add_argument('--split', choices=('train', 'val'), default='train')
    parser.add_argument('--count', type=int, default=10, help='number of scenes')
    parser.add_argument('--seed', type=int, default=0, help='first seed (scene i uses seed+i)')
    parser.add_argument('--shape', type=int, nargs=2, metavar=('H', 'W'), default=None,
                        help='output size (default: the species native size)')
    parser.add_argument('--layouts', choices=('mixed', 'procedural', 'usda'), default=None,
                        help='flower layouts: procedural, real USDA masks, or alternating '
                             '(default: mixed for train, procedural for val)')
    parser.add_argument('--masks-root', default=None,
                        help='folder of USDA layout masks (default: the shared AppleA set)')
    parser.add_argument('-o', '--output', default=None, help='output folder')
    parser.add_argument('--samples', action='store_true',
                        help='(re)write the bundled AppleB-like sample frames and exit')
    parser.add_argument('--calibrate', type=int, default=0, metavar='N',
                        help='print Table 2/3 HSV statistics of N scenes per species and exit')
    parser.add_argument('--calibrate-scale', type=float, default=None,
                        help='render scale for --calibrate (default: the network scale, '
                             'AppleA 0.25, the GoPro sets 0.5)')


def _write_scene(out, name, scene, cv2):
    ok = cv2.imwrite(str(out / 'images' / f'{name}.jpg'),
                     cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR), scene.meta['jpeg_params'])
    ok &= cv2.imwrite(str(out / 'masks' / f'{name}.png'), scene.flower_mask.astype('uint8') * 255)
    ok &= cv2.imwrite(str(out / 'labels' / f'{name}.png'), scene.labels)
    if not ok:
        raise OSError(f'output: cannot write {name} under {out}')


def write_samples(directory=SAMPLES_DIR):
    """Render the three bundled AppleB-like vehicle-camera frames (2704×1520, JPEG q90)."""
    import cv2

    from flower_seg_ros.core.synthetic import render_scene
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, seed in enumerate(SAMPLE_SEEDS):
        scene = render_scene('AppleB', seed, (1520, 2704), jpeg=False)
        path = directory / f'appleb_sample_{k}.jpg'
        cv2.imwrite(str(path), cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 90])
        cv2.imwrite(str(directory / f'appleb_sample_{k}_mask.png'),
                    scene.flower_mask.astype('uint8') * 255)
        paths.append(path)
    return paths


NETWORK_SCALE = {'AppleA': 0.25, 'AppleB': 0.5, 'Peach': 0.5, 'Pear': 0.5}


def calibration_table(count, scale=None, species=None, seed=0):
    """Render ``count`` scenes per species at ``scale`` and compare with Tables 2 and 3.

    ``scale=None`` renders each species at its network scale (``NETWORK_SCALE``: AppleA
    864×1296, the GoPro sets 760×1352), where the profiles were calibrated. Returns a list of
    rows ``(species, level, stat, target, measured)``.
    """
    from flower_seg_ros.core.synthetic import NATIVE_SHAPE, render_scene, SPECIES
    from flower_seg_ros.core.synthetic.hsv_stats import set_statistics, STAT_NAMES
    from flower_seg_ros.core.synthetic.profiles import TABLE2, TABLE3
    rows = []
    for sp in (SPECIES if species is None else species):
        hn, wn = NATIVE_SHAPE[sp]
        f = NETWORK_SCALE[sp] if scale is None else scale
        shape = (max(16, int(round(hn * f))), max(16, int(round(wn * f))))
        scenes = [render_scene(sp, seed + i, shape) for i in range(count)]
        img, flo = set_statistics(scenes)
        for level, target, got in (('image', TABLE2[sp], img), ('flower', TABLE3[sp], flo)):
            for name, t, g in zip(STAT_NAMES, target, got):
                rows.append((sp, level, name, t, g))
    return rows


def run(args):
    import sys

    import cv2
    from tqdm import tqdm

    from flower_seg_ros.core.synthetic import (
        load_layout_mask, render_scene, SCENE_CLASSES, usda_mask_paths)
    from flower_seg_ros.core.validation import check_int

    if args.samples:
        for path in write_samples():
            print(f'wrote {path} ({path.stat().st_size / 1e6:.2f} MB)')
        return 0
    if args.calibrate:
        check_int(args.calibrate, 'calibrate', 1)
        print(f'{"species":8s} {"level":7s} {"stat":6s} {"paper":>8s} {"synth":>8s}')
        for sp, level, name, t, g in calibration_table(args.calibrate, args.calibrate_scale):
            print(f'{sp:8s} {level:7s} {name:6s} {t:8.1f} {g:8.1f}')
        return 0
    if args.output is None:
        print('error: -o/--output is required', file=sys.stderr)
        return 2
    try:
        count = check_int(args.count, 'count', 1)
        check_int(args.seed, 'seed', 0)
        shape = None
        if args.shape is not None:
            shape = (check_int(args.shape[0], 'shape', 16), check_int(args.shape[1], 'shape', 16))
        layouts = args.layouts or ('mixed' if args.split == 'train' else 'procedural')
        masks = []
        if layouts != 'procedural':
            try:
                masks = usda_mask_paths(args.masks_root)
            except ValueError as exc:
                if layouts == 'usda':
                    raise
                print(f'warning: {exc}; using procedural layouts', file=sys.stderr)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    out = pathlib.Path(args.output)
    for sub in ('images', 'masks', 'labels'):
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / 'classes.txt').write_text(''.join(f'{i} {c}\n' for i, c in enumerate(SCENE_CLASSES)))
    base = args.seed + (VAL_SEED_OFFSET if args.split == 'val' else 0)
    for i in tqdm(range(count), desc=f'synth {args.species} {args.split}', unit='scene'):
        seed = base + i
        layout = None
        if masks and (layouts == 'usda' or i % 2 == 1):
            mask = load_layout_mask(masks[(seed // (1 if layouts == 'usda' else 2)) % len(masks)])
            layout = mask[:, ::-1] if (seed // len(masks)) % 2 else mask
        scene = render_scene(args.species, seed, shape, layout_mask=layout, jpeg=False)
        _write_scene(out, f'{args.species}_{args.split}_{i:05d}', scene, cv2)
    print(f'wrote {count} scenes to {out}')
    return 0
