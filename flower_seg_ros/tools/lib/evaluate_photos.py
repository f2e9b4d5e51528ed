"""``flower-seg evaluate --data DIR --model W [--baseline W0]``: before and after on one's photos.

The before/after table of a few-shot fine-tuning on the user's own labelled photographs
(``flower-seg annotate``'s layout, or ``images/`` + ``masks/``, or the USDA release): every
photograph is scored once per weights file by the pipeline, and F1, precision and recall of
the CNN (fg > τ0) and of CNN + RGR come from :mod:`flower_seg_ros.core.metrics` over the
summed TP/FP/FN at every τ0 of the sweep, because the best τ0 moves after fine-tuning
(:func:`~flower_seg_ros.core.training.evaluation.labelled_photo_scores`). Only labelled pixels
count: all of a photograph with a mask, the traced ones of a partly labelled photograph.

``--baseline`` defaults to the weights ``--model`` was fine-tuned from (its model card), else
the shipped weights. Photographs the model was trained on score high by construction: the
held-out check of ``flower-seg train --data`` measures unseen ones; here, say which are which.
Writes ``OUT/report.md``, ``OUT/results.json`` and ``OUT/tau0_sweep.csv``.
"""

import csv
import datetime
import json
from pathlib import Path
import sys

METHODS = (('rgr', 'CNN + RGR'), ('cnn', 'CNN (fg > τ0)'))


def wanted(args):
    """Return True when ``flower-seg evaluate`` should make the before/after table."""
    if getattr(args, 'baseline', None):
        return True
    if args.data is None:
        return False
    from flower_seg_ros.core.datasets import dataset_layout
    return dataset_layout(args.data) == 'annotate'


def baseline_path(model_path, given=None):
    """Weights to compare against: ``given``, else the few-shot base of ``model_path``."""
    from flower_seg_ros.core.network import default_model_path, load_flower_net
    if given:
        return Path(given)
    info = load_flower_net(model_path).training_info.get('few_shot') or {}
    base = (info.get('base_weights') or {}).get('path')
    if base and Path(base).is_file():
        return Path(base)
    return default_model_path()


def best_tau0(sweep):
    """Return ``(tau0, f1)`` of the highest F1 in ``{tau: scores}``."""
    tau = max(sweep, key=lambda t: (sweep[t]['f1'], -float(t)))
    return float(tau), float(sweep[tau]['f1'])


def render_table(results, tau0):
    """Markdown table: F1 (precision / recall) before and after at every τ0, best marked."""
    names = list(results['models'])
    columns = [f'{label}: {name}' for _, label in METHODS for name in names]
    head = '| τ0 | ' + ' | '.join(columns) + ' |'
    lines = [head, '|' + '---|' * (1 + len(METHODS) * len(names))]
    best = {(key, name): best_tau0(results['models'][name][key]) for key, _ in METHODS
            for name in names}
    for tau in results['taus']:
        cells = []
        for key, _ in METHODS:
            for name in names:
                s = results['models'][name][key][f'{tau:g}']
                mark = ' **best**' if best[(key, name)][0] == tau else ''
                cells.append(f'{100 * s["f1"]:.1f} ({100 * s["precision"]:.0f} / '
                             f'{100 * s["recall"]:.0f}){mark}')
        lines.append(f'| {tau:g}{" (default)" if tau == tau0 else ""} | '
                     + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def run(args):
    """Score the labelled photographs of ``args.data`` with the baseline and the model."""
    from flower_seg_ros.core import datasets
    from flower_seg_ros.core.network import default_model_path, load_flower_net
    from flower_seg_ros.core.training.evaluation import labelled_photo_scores

    try:
        taus = sorted({float(t) for t in args.sweep} | {float(args.tau0)})
        if args.data is None:
            raise ValueError('--baseline: compares weights on --data DIR (labelled photographs)')
        layout = datasets.dataset_layout(args.data)
        split = None if layout not in ('usda', 'splits') or args.split == 'all' else args.split
        samples = [s for s in datasets.find_dataset(args.data, split=split)
                   if s.status != 'unlabelled']
        if not samples:
            raise ValueError(f'--data: no labelled photograph in {args.data} (label some with '
                             '`flower-seg annotate`)')
        if args.images is not None:
            samples = samples[:args.images]
        model_path = Path(args.model) if args.model else default_model_path()
        paths = {'before': baseline_path(model_path, args.baseline), 'after': model_path}
        if paths['before'].resolve() == paths['after'].resolve():
            paths = {'model': model_path}
        models = {name: load_flower_net(path, device=args.device) for name, path in paths.items()}
        results = {'taus': taus, 'tau0': args.tau0, 'data': str(args.data),
                   'weights': {n: str(p) for n, p in paths.items()},
                   'trained_on': {n: [p['name'] for p in (m.training_info.get('few_shot') or {})
                                      .get('photos', [])] for n, m in models.items()},
                   'models': {}}
        for name, model in models.items():
            print(f'flower-seg evaluate: scoring {len(samples)} photographs with {paths[name]}',
                  file=sys.stderr)
            results['models'][name] = labelled_photo_scores(
                model, samples, args.scale, taus, progress=not args.no_progress)
    except ValueError as error:                      # ModelFileError is a ValueError
        print(f'flower-seg evaluate: {error}', file=sys.stderr)
        return 2
    skipped = {p: r for m in results['models'].values() for p, r in m['skipped']}
    for path, reason in skipped.items():
        print(f'flower-seg evaluate: skipped {path}: {reason}', file=sys.stderr)
    names = set(results['trained_on'].get('after') or results['trained_on'].get('model') or [])
    seen = sorted(names & {s.name for s in samples})
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    table = render_table(results, args.tau0)
    scored = [p['name'] for p in next(iter(results['models'].values()))['photos']]
    lines = ['# Before and after fine-tuning, on the labelled photographs', '',
             f'Date {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; data '
             f'`{args.data}` ({len(scored)} photographs: ' + ', '.join(scored) + '); '
             + '; '.join(f'{n} `{p}`' for n, p in results['weights'].items()) + '.', '',
             'F1 % (precision / recall) over the labelled pixels (every pixel of a photograph '
             'with a mask, the traced ones otherwise), TP/FP/FN summed over the photographs; '
             'best τ0 of each column in bold.', '', table, '']
    for key, label in METHODS:
        lines.append(f'- Best τ0, {label}: ' + ', '.join(
            f'{name} {best_tau0(m[key])[0]:g} (F1 {100 * best_tau0(m[key])[1]:.1f} %)'
            for name, m in results['models'].items()))
    if seen:
        lines.append(f'- The model was trained on {len(seen)} of these photographs ('
                     + ', '.join(seen) + '): their figures are not held-out ones.')
    if skipped:
        lines.append('- Skipped: ' + '; '.join(f'`{p}`: {r}' for p, r in skipped.items()))
    results['trained_on_scored'] = seen
    (out / 'report.md').write_text('\n'.join(lines) + '\n')
    (out / 'results.json').write_text(json.dumps(results, indent=1))
    with open(out / 'tau0_sweep.csv', 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(['weights', 'method', 'tau0', 'f1', 'precision', 'recall', 'iou'])
        for name, m in results['models'].items():
            for key, label in METHODS:
                for tau in taus:
                    s = m[key][f'{tau:g}']
                    writer.writerow([name, label, f'{tau:g}'] + [
                        f'{s[k]:.4f}' for k in ('f1', 'precision', 'recall', 'iou')])
    print(table)
    print(f'flower-seg evaluate: wrote {out / "report.md"}', file=sys.stderr)
    return 0
