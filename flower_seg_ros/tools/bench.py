"""``flower-seg bench``: time each core pipeline stage on synthetic full-size inputs.

For every ``--sizes`` entry (default 2704x1520 and 5184x3456) a deterministic orchard-like
scene is drawn procedurally here (foliage texture, branches, sky gaps, clusters of
five-petal blossoms covering about 2.5 % of the pixels, flowers about 2.1 % of the image
width across, like the paper's photos) together with network-like score maps: coarse
(computed at 1/4 resolution and upsampled), blurred and noisy around the flowers, some
flowers scored weakly, and a few false-positive blobs. The stages are then timed on it:

- split / fuse: portraits of the full-resolution image (r = 321, s = 10 %) and fusion of
  2-channel float32 portrait scores; ``split+fuse`` is their sum; once into freshly
  allocated arrays and once into reused ``out=`` arrays, as :class:`FlowerSegmenter` does
  for a stream of same-sized frames (fresh multi-megabyte arrays cost page faults);
- resize / resize_back: image to network scale and the fused maps back;
- softmax (Eq. 2) on full-resolution maps;
- RGR with ``--sets`` Monte Carlo sets on the full-resolution image and scores, at each
  ``--rgr-work-scales`` value (1.0 = refine at full resolution as the paper; 0.5 = half);
- the other refinement choices of :func:`flower_seg_ros.core.refinement.refine`: ``none``
  (``S > tau0``), ``densecrf`` (default weights) at each ``--crf-work-scales`` value, and
  ``rgr+densecrf`` with RGR and the CRF both at each of those values (``--no-crf``: skip
  the CRF rows); each one's IoU against the input's truth is printed after the table;
- counting of the RGR mask (plain and with touching-flower splitting);
- the network, when weights are available (``--model``, default: the shipped weights), on
  the portraits of the image at ``--scale``; MP/s is of the input image.

MP/s is megapixels of the full-resolution input per second of the median time over
``--repeat`` runs. Peak RSS is the process's maximum resident set size so far
(``resource.getrusage``), printed after each size.
"""

import math
import resource
import statistics
import sys
import time

from flower_seg_ros.core.defaults import DEFAULT_SCALE, refinement_work_scales
from flower_seg_ros.tools.options import add_model_option, add_scale_option

HELP = ('Time each core stage (split, fuse, softmax, RGR / DenseCRF / none, counting, network) '
        'on synthetic inputs.')

DEFAULT_SIZES = '2704x1520,5184x3456'
#: Work scales timed by default: full resolution (the paper's) and the shipped RGR's; the CRF
#: at full and half resolution (the shipped CRF runs at a quarter: --crf-work-scales 0.25).
DEFAULT_RGR_WORK_SCALES = f'1.0,{refinement_work_scales(DEFAULT_SCALE)[0]:g}'
DEFAULT_CRF_WORK_SCALES = '1.0,0.5'
COVERAGE = 0.025


def add_arguments(parser):
    parser.add_argument('--sizes', default=DEFAULT_SIZES,
                        help=f'comma-separated WIDTHxHEIGHT inputs (default {DEFAULT_SIZES})')
    parser.add_argument('--repeat', type=int, default=3,
                        help='timed runs per stage; the median is reported (default 3)')
    parser.add_argument('--sets', type=int, default=10,
                        help='RGR Monte Carlo sets (default 10)')
    parser.add_argument('--rgr-work-scales', default=DEFAULT_RGR_WORK_SCALES, metavar='LIST',
                        help='comma-separated RGR work_scale values to time (default '
                             f'{DEFAULT_RGR_WORK_SCALES}: the paper full-resolution refinement '
                             'and the node default)')
    parser.add_argument('--crf-work-scales', default=DEFAULT_CRF_WORK_SCALES, metavar='LIST',
                        help='comma-separated DenseCRF work_scale values to time (default '
                             f'{DEFAULT_CRF_WORK_SCALES}: full and half resolution; the node '
                             f'runs it at {refinement_work_scales(DEFAULT_SCALE)[1]:g}); '
                             'rgr+densecrf is timed at each with RGR at the same scale')
    parser.add_argument('--no-crf', action='store_true',
                        help='do not time densecrf and rgr+densecrf')
    add_model_option(parser, 'network weights to time (if present)')
    parser.add_argument('--no-network', action='store_true', help='do not time the network')
    parser.add_argument('--untrained-network', action='store_true',
                        help='if no weights file is available, time a freshly built network of '
                             'the same architecture (random weights: same speed, no scores)')
    add_scale_option(parser, text='image-to-network scale for resize and the network '
                                  f'(default: the pipeline default, {DEFAULT_SCALE:g})')
    parser.add_argument('--network-repeat', type=int, default=1,
                        help='timed network runs per size (default 1; it is slow on CPU)')
    parser.add_argument('--device', default='cpu', help='torch device for the network')
    parser.add_argument('--seed', type=int, default=0, help='seed of the synthetic input')


def parse_work_scales(text, name='rgr-work-scales'):
    """Parse ``'1.0,0.5'`` into ``[1.0, 0.5]``; each must lie in (0, 1] (errors name ``name``)."""
    try:
        values = [float(item) for item in text.split(',') if item.strip()]
    except ValueError:
        raise ValueError(f'{name}: expected numbers like 1.0,0.5, got {text!r}')
    if not values or any(not 0.0 < v <= 1.0 for v in values):
        raise ValueError(f'{name}: each value must lie in (0, 1], got {text!r}')
    return values


def parse_sizes(text):
    """Parse ``'2704x1520,5184x3456'`` into a list of (height, width)."""
    sizes = []
    for item in str(text).split(','):
        item = item.strip().lower()
        if not item:
            continue
        parts = item.split('x')
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise ValueError(f'sizes: expected WIDTHxHEIGHT, got {item!r}')
        width, height = int(parts[0]), int(parts[1])
        if width < 16 or height < 16:
            raise ValueError(f'sizes: {item!r} is smaller than 16x16')
        sizes.append((height, width))
    if not sizes:
        raise ValueError('sizes: no sizes given')
    return sizes


# --------------------------------------------------------------------------------------------
# Synthetic input

def _smooth_noise(rng, shape, cell, channels=1):
    """Return float32 noise of ``shape`` (H, W) varying over ``cell`` pixels, ~unit variance."""
    import cv2
    import numpy as np

    small = (max(2, shape[0] // cell + 2), max(2, shape[1] // cell + 2))
    noise = rng.standard_normal(small + (channels,)).astype(np.float32)
    big = cv2.resize(noise, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    return big.reshape(shape + (channels,)) if channels > 1 else big.reshape(shape)


def _add_grain(rng, image, tile=257, amplitude=6):
    """Add sensor-like per-pixel grain in place, tiled from a random tile (fast)."""
    import cv2
    import numpy as np

    height, width = image.shape[:2]
    grain = rng.integers(-amplitude, amplitude + 1, size=(tile, tile, 3)).astype(np.int16)
    reps = (-(-height // tile), -(-width // tile), 1)
    full = np.tile(grain, reps)[:height, :width]
    cv2.add(image, np.clip(full, 0, None).astype(np.uint8), dst=image)
    cv2.subtract(image, np.clip(-full, 0, None).astype(np.uint8), dst=image)


def _draw_flower(image, mask, center, radius, angle, colour, rng):
    import cv2

    cx, cy = center
    petal_len = max(2, int(round(radius * 0.55)))
    petal_wid = max(2, int(round(radius * 0.42)))
    for k in range(5):
        a = angle + k * 2.0 * math.pi / 5.0
        px = int(round(cx + math.cos(a) * radius * 0.45))
        py = int(round(cy + math.sin(a) * radius * 0.45))
        deg = math.degrees(a)
        shade = tuple(int(max(0, min(255, c + rng.integers(-12, 13)))) for c in colour)
        cv2.ellipse(image, (px, py), (petal_len, petal_wid), deg, 0, 360, shade, -1,
                    cv2.LINE_AA)
        cv2.ellipse(mask, (px, py), (petal_len, petal_wid), deg, 0, 360, 1, -1)
    centre_r = max(1, int(round(radius * 0.18)))
    cv2.circle(image, (cx, cy), centre_r, (210, 190, 60), -1, cv2.LINE_AA)
    cv2.circle(mask, (cx, cy), centre_r, 1, -1)


def make_bench_input(shape, seed=0, coverage=COVERAGE):
    """Return ``(image, truth, m_b, m_f)`` for a synthetic orchard frame of ``shape`` (H, W).

    ``image`` is uint8 RGB, ``truth`` the bool flower mask (``coverage`` of the pixels, to
    within one flower cluster), ``m_b`` / ``m_f`` float32 raw network-like scores at full
    resolution. Deterministic for a seed.
    """
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    height, width = shape
    # Background at half resolution (foliage textured at two scales, sky gaps), upsampled.
    half = (max(1, height // 2), max(1, width // 2))
    leaf = _smooth_noise(rng, half, max(4, width // 120), channels=3)
    fine = _smooth_noise(rng, half, max(2, width // 800))
    base = leaf * 22.0
    base += (25.0 * fine)[:, :, None]
    base += np.array([62.0, 105.0, 45.0], np.float32)
    sky = _smooth_noise(rng, half, max(8, width // 24)) > 1.3
    base[sky] = (170.0, 195.0, 225.0)
    small = np.clip(base, 0, 255).astype(np.uint8)
    image = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    for _ in range(30):  # branches
        x0, y0 = rng.uniform(0, width), rng.uniform(0, height)
        length = width * rng.uniform(0.05, 0.25)
        angle = rng.uniform(0, 2 * math.pi)
        x1, y1 = x0 + length * math.cos(angle), y0 + length * math.sin(angle)
        thick = int(max(2, width * rng.uniform(0.002, 0.006)))
        cv2.line(image, (int(x0), int(y0)), (int(x1), int(y1)), (85, 65, 50), thick, cv2.LINE_AA)
    # Blossoms, in clusters of 2-6, until the coverage is reached.
    truth = np.zeros(shape, np.uint8)
    weak = np.zeros(shape, np.uint8)
    diameter = 0.021 * width
    target = coverage * height * width
    while np.count_nonzero(truth) < target:
        cx, cy = rng.uniform(0.03, 0.97) * width, rng.uniform(0.03, 0.97) * height
        weak_cluster = rng.random() < 0.15
        for _ in range(int(rng.integers(2, 7))):
            radius = max(3.0, 0.5 * diameter * rng.uniform(0.8, 1.2))
            fx = int(round(cx + rng.normal(0.0, diameter * 0.8)))
            fy = int(round(cy + rng.normal(0.0, diameter * 0.8)))
            white = int(rng.integers(215, 250))
            colour = (white, white - int(rng.integers(0, 12)), white - int(rng.integers(0, 25)))
            _draw_flower(image, truth, (fx, fy), radius, rng.uniform(0, 2 * math.pi), colour, rng)
            if weak_cluster:
                cv2.circle(weak, (fx, fy), int(radius * 1.2), 1, -1)
    _add_grain(rng, image)
    m_b, m_f = _bench_scores(rng, truth, weak, diameter)
    return image, truth.astype(bool), m_b, m_f


def _bench_scores(rng, truth, weak, diameter):
    """Return coarse, blurred, noisy network-like raw scores for the flower mask ``truth``.

    Scores are built at 1/4 resolution (a network's output is coarse) and upsampled: the
    flower probability is the blurred mask (so it spills past the petals), weakened on some
    clusters, plus a few flower-sized false-positive blobs of middling confidence and noise
    that is strongest near the flowers (the uncertain band).
    """
    import cv2
    import numpy as np

    height, width = truth.shape
    step = 4
    small = (max(1, width // step), max(1, height // step))
    t = cv2.resize(truth.astype(np.float32), small, interpolation=cv2.INTER_AREA)
    w = cv2.resize(weak.astype(np.float32), small, interpolation=cv2.INTER_AREA)
    sigma = max(0.8, diameter / step * 0.35)
    prob = cv2.GaussianBlur(t, (0, 0), sigma)
    prob = np.clip(prob * 1.5, 0.0, 1.0)
    prob *= 1.0 - 0.55 * np.clip(w * 2.0, 0.0, 1.0)
    blobs = np.zeros((small[1], small[0]), np.float32)
    for _ in range(max(3, int(height * width / 5e5))):
        cx, cy = int(rng.integers(0, small[0])), int(rng.integers(0, small[1]))
        rad = max(1, int(diameter / step * rng.uniform(0.3, 0.7)))
        cv2.circle(blobs, (cx, cy), rad, float(rng.uniform(0.35, 0.8)), -1)
    prob = np.maximum(prob, cv2.GaussianBlur(blobs, (0, 0), sigma))
    near = cv2.GaussianBlur(t, (0, 0), 3.0 * sigma)
    near = np.clip(near / max(float(near.max()), 1e-6) * 4.0, 0.0, 1.0)
    noise = _smooth_noise(rng, prob.shape, 3)
    logit = 10.0 * (prob - 0.4) + (0.5 + 1.5 * near) * noise
    logit = cv2.resize(logit, (width, height), interpolation=cv2.INTER_LINEAR)
    m_f = logit * 0.5
    m_b = -m_f
    return m_b, m_f


# --------------------------------------------------------------------------------------------
# Timing

def _time(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return out, times


def peak_rss_mb():
    """Return the peak resident set size of this process in MiB (Linux: ru_maxrss is KiB)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != 'darwin' else rss / 2 ** 20


def _resolve_model(args):
    if args.no_network:
        return None, 'disabled (--no-network)'
    from pathlib import Path

    if args.model is not None:
        return Path(args.model), None
    try:
        from flower_seg_ros.core.network import default_model_path
    except ImportError as exc:  # torch missing
        return None, f'network module unavailable ({exc})'
    path = default_model_path()
    if not path.is_file():
        return None, f'no shipped weights at {path}'
    return path, None


def bench_size(shape, args, config, scorer=None, out=print):
    """Time every stage on one synthetic input of ``shape``; return a list of row dicts."""
    import numpy as np

    from flower_seg_ros.core.counting import count_flowers
    from flower_seg_ros.core.metrics import confusion, segmentation_scores
    from flower_seg_ros.core.normalization import softmax_scores
    from flower_seg_ros.core.portraits import (
        fuse_portraits, resize_image, resize_scores, score_portraits, split_portraits)
    from flower_seg_ros.core.refinement import (
        DenseCRFParams, refine, refine_rgr, RGRDenseCRFParams, RGRParams, ThresholdParams,
        warm_up)

    height, width = shape
    mp = height * width / 1e6
    start = time.perf_counter()
    image, truth, m_b, m_f = make_bench_input(shape, seed=args.seed)
    made = time.perf_counter() - start
    out(f'\n{width}x{height} ({mp:.2f} MP): synthetic input in {made:.2f} s, flower coverage '
        f'{100 * truth.mean():.2f} %')
    rows = []
    repeat = args.repeat

    def add(stage, times, note=''):
        med = statistics.median(times)
        rows.append({'size': f'{width}x{height}', 'stage': stage, 'median_s': med,
                     'best_s': min(times), 'mp_per_s': mp / med if med > 0 else math.inf,
                     'note': note})

    r, s = config.portrait_size, config.overlap
    (portraits, layout), t_split = _time(lambda: split_portraits(image, r, s), repeat)
    add('split', t_split, f'{layout.count} portraits {r}x{r}, s={s:g}')
    maps = np.stack([m_b, m_f], axis=2)
    score_portraits_full, _ = split_portraits(maps, r, s)
    scores = np.ascontiguousarray(score_portraits_full.transpose(0, 3, 1, 2))
    del score_portraits_full
    fused, t_fuse = _time(lambda sc=scores: fuse_portraits(sc, layout), repeat)
    if not (np.array_equal(fused[0], m_b) and np.array_equal(fused[1], m_f)):
        raise RuntimeError('fusion did not reproduce the score maps')
    del maps
    add('fuse', t_fuse, '2-channel float32 scores')
    add('split+fuse', [a + b for a, b in zip(t_split, t_fuse)],
        'fresh arrays; issue target >= 100 MP/s')
    # The pipeline reuses its work arrays across same-sized frames: time that too.
    fused_buf = np.empty_like(fused)
    _, t_split_r = _time(lambda p=portraits: split_portraits(image, r, s, out=p), repeat)
    add('split (reused out)', t_split_r, 'out= buffer, as FlowerSegmenter does')
    _, t_fuse_r = _time(lambda sc=scores, fb=fused_buf: fuse_portraits(sc, layout, out=fb),
                        repeat)
    add('fuse (reused out)', t_fuse_r, 'out= buffer')
    add('split+fuse (reused out)', [a + b for a, b in zip(t_split_r, t_fuse_r)],
        'issue target >= 100 MP/s')
    del portraits, fused_buf

    del scores
    small, t_resize = _time(lambda: resize_image(image, config.scale), repeat)
    add('resize', t_resize, f'to scale {config.scale:g} ({small.shape[1]}x{small.shape[0]})')
    small_maps = resize_scores(np.stack([m_b, m_f]), small.shape[:2])
    _, t_back = _time(lambda: resize_scores(small_maps, shape), repeat)
    add('resize_back', t_back, 'fused maps to image size')

    (bg, fg), t_soft = _time(lambda: softmax_scores(m_b, m_f), repeat)
    add('softmax', t_soft, 'Eq. 2')

    warm_up()
    target = ' (issue target <= 0.3 s at 2704x1520)' if (width, height) == (2704, 1520) else ''
    rgr_ious = []
    for work_scale in args.work_scales:
        params = RGRParams(n_sets=args.sets, work_scale=work_scale)
        rgr_result, t_rgr = _time(lambda p=params: refine_rgr(image, fg, p), repeat)
        add(f'rgr ({args.sets} sets, x{work_scale:g})', t_rgr,
            f'tau0={params.tau0:g}, work_scale={work_scale:g}' + target)
        rgr_ious.append(
            (work_scale, segmentation_scores(confusion(rgr_result.mask, truth))['iou']))
        if work_scale == args.work_scales[0]:
            result = rgr_result
    other_ious = []
    none_result, t_none = _time(
        lambda: refine(image, fg, 'none', ThresholdParams(tau0=params.tau0)), repeat)
    add('none (S > tau0)', t_none, f'tau0={params.tau0:g}')
    other_ious.append(('none', segmentation_scores(confusion(none_result.mask, truth))['iou']))
    for work_scale in ([] if args.no_crf else args.crf_work_scales):
        crf = DenseCRFParams(work_scale=work_scale)
        crf_result, t_crf = _time(
            lambda c=crf: refine(image, fg, 'densecrf', c, bg_score=bg), repeat)
        add(f'densecrf (x{work_scale:g})', t_crf,
            f'{crf.iterations} iterations, work_scale={work_scale:g}, 1 thread')
        other_ious.append((f'DenseCRF x{work_scale:g}',
                           segmentation_scores(confusion(crf_result.mask, truth))['iou']))
    for work_scale in ([] if args.no_crf else args.crf_work_scales):
        both = RGRDenseCRFParams(rgr=RGRParams(n_sets=args.sets, work_scale=work_scale),
                                 densecrf=DenseCRFParams(work_scale=work_scale))
        both_result, t_both = _time(
            lambda b=both: refine(image, fg, 'rgr+densecrf', b), repeat)
        add(f'rgr+densecrf (x{work_scale:g})', t_both,
            f'RGR {args.sets} sets then the CRF on its vote, both x{work_scale:g}')
        other_ious.append((f'RGR+DenseCRF x{work_scale:g}',
                           segmentation_scores(confusion(both_result.mask, truth))['iou']))
    counted, t_count = _time(lambda: count_flowers(result.mask), repeat)
    add('count', t_count, f'{counted.count} flowers')
    split, t_split_count = _time(lambda: count_flowers(result.mask, split_touching=True), repeat)
    add('count (split touching)', t_split_count, f'{split.count} flowers')

    if scorer is not None:
        net_portraits, _ = split_portraits(small, r, s)
        score_portraits(net_portraits[:1], scorer, config.batch_size)  # warm-up
        _, t_net = _time(lambda: score_portraits(net_portraits, scorer, config.batch_size),
                         max(1, args.network_repeat))
        frozen = getattr(scorer, 'frozen', False)
        add('network', t_net, f'{net_portraits.shape[0]} portraits at scale {config.scale:g}'
            f'{", frozen (CPU default)" if frozen else ""}; MP/s of the input image')
        if frozen:
            # The eager model beside it, so that the frozen copy's gain is measured in one run.
            from flower_seg_ros.core.network import TorchPortraitScorer

            eager = TorchPortraitScorer(scorer.model, device=scorer.device,
                                        batch_size=config.batch_size, frozen=False)
            score_portraits(net_portraits[:1], eager, config.batch_size)  # warm-up
            _, t_eager = _time(lambda: score_portraits(net_portraits, eager, config.batch_size),
                               max(1, args.network_repeat))
            add('network (eager)', t_eager, f'the same model not frozen, batches of '
                f'{config.batch_size}')

    thr_iou = segmentation_scores(confusion(fg > params.tau0, truth))['iou']
    rgr_text = ', '.join([f'RGR x{ws:g} {100 * iou:.1f} %' for ws, iou in rgr_ious]
                         + [f'{name} {100 * iou:.1f} %' for name, iou in other_ious[1:]])
    out(f'  sanity: IoU vs truth: {rgr_text}, S > tau0 {100 * thr_iou:.1f} %; '
        f'uncertain band (tau_b < S <= tau_f): '
        f'{100 * np.mean((fg > params.tau_b) & (fg <= params.tau_f_value)):.2f} % of pixels')
    return rows


def format_rows(rows):
    """Return the timing rows as a fixed-width table."""
    lines = [f'{"size":<10} {"stage":<24} {"median s":>9} {"best s":>9} {"MP/s":>9}  note',
             '-' * 90]
    for row in rows:
        lines.append(f'{row["size"]:<10} {row["stage"]:<24} {row["median_s"]:9.4f} '
                     f'{row["best_s"]:9.4f} {row["mp_per_s"]:9.1f}  {row["note"]}')
    return '\n'.join(lines)


def run(args):
    from flower_seg_ros.core.pipeline import PipelineConfig

    try:
        sizes = parse_sizes(args.sizes)
        config = PipelineConfig() if args.scale is None else PipelineConfig(scale=args.scale)
        if args.repeat < 1:
            raise ValueError(f'repeat: must be at least 1, got {args.repeat}')
        if args.sets < 1:
            raise ValueError(f'sets: must be at least 1, got {args.sets}')
        args.work_scales = parse_work_scales(args.rgr_work_scales)
        args.crf_work_scales = parse_work_scales(args.crf_work_scales, 'crf-work-scales')
    except ValueError as exc:
        print(f'flower-seg bench: {exc}', file=sys.stderr)
        return 2

    scorer = None
    model_path, why_not = _resolve_model(args)
    if model_path is not None or (args.untrained_network and not args.no_network):
        from flower_seg_ros.core.network import (
            build_flower_net, load_flower_net, TorchPortraitScorer)

        if model_path is not None:
            try:
                model = load_flower_net(model_path, device=args.device)
            except ValueError as exc:
                print(f'flower-seg bench: {exc}', file=sys.stderr)
                return 1
            print(f'network: {model_path}')
        else:
            model = build_flower_net(pretrained_encoder=False).eval()
            print(f'network: UNTRAINED FlowerNet with random weights ({why_not}); '
                  'timing only')
        scorer = TorchPortraitScorer(model, device=args.device, batch_size=config.batch_size)
    else:
        print(f'network: not timed, {why_not}')

    all_rows = []
    for shape in sizes:
        rows = bench_size(shape, args, config, scorer)
        all_rows.extend(rows)
        print(format_rows(rows))
        print(f'  peak RSS so far: {peak_rss_mb():.0f} MiB')
    print(f'\nrepeat={args.repeat} (median reported), MP/s = input megapixels / median seconds; '
          f'peak RSS {peak_rss_mb():.0f} MiB')
    return 0
