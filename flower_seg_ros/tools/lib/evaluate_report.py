"""Outputs of ``flower-seg evaluate``: the τ0 sweep plot, CSV/JSON files, the reports.

:func:`write_outputs` writes ``report.md`` (:func:`render_report`), ``summary.csv``,
``per_image.csv``, ``tau0_sweep.csv``, ``results.json`` and, when measured,
``real_photos.csv``, ``real_negatives.csv`` and ``crf_sweep.csv``; :func:`plot_sweep` draws
``tau0_sweep.png``; :func:`render_table` and :func:`render_negatives_table` are the plain-text
tables printed on the terminal.
"""

import csv
import json
import math
from pathlib import Path

from flower_seg_ros.tools.lib.evaluate_real import METHOD_NAMES, REFINEMENT_LABELS
from flower_seg_ros.tools.lib.evaluate_sets import SCORE_KEYS

# Table 4 of the paper (%, IoU / F1 / recall / precision), real photographs.
PAPER_TABLE4 = {
    'AppleA': {'HSV-based': (28.0, 43.7, 56.5, 35.7), 'Sppx+Clarifai': (51.3, 67.8, 73.2, 63.1),
               'DeepLab+RGR': (71.4, 83.3, 87.7, 79.4)},
    'AppleB': {'HSV-based': (49.3, 66.0, 58.9, 75.1), 'Sppx+Clarifai': (50.6, 67.2, 68.4, 66.1),
               'DeepLab+RGR': (63.0, 77.3, 91.2, 67.1)},
    'Peach': {'HSV-based': (0.1, 1.4, 1.4, 1.6), 'Sppx+Clarifai': (49.1, 67.2, 71.3, 61.2),
              'DeepLab+RGR': (59.0, 74.2, 64.8, 86.8)},
    'Pear': {'HSV-based': (39.7, 56.8, 65.6, 50.1), 'Sppx+Clarifai': (40.5, 57.6, 49.6, 68.7),
             'DeepLab+RGR': (75.4, 86.0, 79.2, 94.1)},
}


def plot_sweep(results, path, tau0):
    """Write the Fig. 10-style plot: F1 vs τ0 per dataset (CNN+RGR solid, fg > τ0 dashed).

    Other refinements get their own marker; a τ0-independent one (DenseCRF) a dotted line.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    colours = {'AppleA': 'tab:red', 'AppleB': 'tab:blue', 'Peach': 'tab:purple',
               'Pear': 'tab:green'}
    for name, res in results.items():
        colour = colours.get(name)
        independent = res.get('sweep_tau0_independent', [])
        # The refinements first, then the thresholded CNN (the legend order of the paper).
        order = sorted(res['sweep'], key=lambda method: method == METHOD_NAMES['cnn'])
        for method in order:
            curve = res['sweep'][method]
            taus = sorted(curve, key=float)
            if not taus:
                continue
            short = next((label for key, label in REFINEMENT_LABELS.items()
                          if METHOD_NAMES[key] == method), 'fg>τ0')
            style = {'CNN + RGR': '-o', METHOD_NAMES['cnn']: '--',
                     METHOD_NAMES['rgr+densecrf']: '-^'}.get(method, ':s')
            ax.plot([float(t) for t in taus], [100 * curve[t]['f1'] for t in taus], style,
                    color=colour, label=f'{name} {short}' + (
                        ' (τ0-indep.)' if method in independent else ''),
                    markersize=4, alpha=0.6 if method == METHOD_NAMES['cnn'] else 1.0)
    ax.axvline(tau0, color='grey', linewidth=0.8, linestyle=':')
    ax.set_xlabel('τ0')
    ax.set_ylabel('F1 (%)')
    ax.set_title('Segmentation F1 vs τ0 (synthetic validation sets)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _pct(value):
    return '–' if value is None or (isinstance(value, float) and math.isnan(value)) \
        else f'{100 * value:.1f}%'


def _percent(value):
    return '–' if value is None else f'{value:.1f}%'


def write_outputs(out_dir, info, results, rows, real, real_rows, tau0, sweep, negatives=None,
                  negative_rows=None):
    """Write report.md, summary.csv, per_image.csv, tau0_sweep.csv and results.json.

    When measured, also real_photos.csv, real_negatives.csv and crf_sweep.csv.
    """
    out_dir = Path(out_dir)
    with open(out_dir / 'per_image.csv', 'w', newline='') as stream:
        fields = ['set', 'image', 'seed', 'method', 'tp', 'fp', 'fn', 'tn', *SCORE_KEYS,
                  'true_count', 'predicted_count', 'height', 'width']
        writer = csv.DictWriter(stream, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    with open(out_dir / 'summary.csv', 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(['set', 'method', 'images', *SCORE_KEYS, 'tp', 'fp', 'fn',
                         'count_mae', 'count_mape_percent', 'true_flowers',
                         'predicted_flowers'])
        for name, res in results.items():
            for method, m in res['methods'].items():
                c = m['counts']
                writer.writerow([name, method, res['images'],
                                 *(f'{m[k]:.4f}' for k in SCORE_KEYS), m['tp'], m['fp'],
                                 m['fn'], f'{c["mae"]:.3f}',
                                 '' if c['mape_percent'] is None else f'{c["mape_percent"]:.2f}',
                                 c['true_total'], c['predicted_total']])
    with open(out_dir / 'tau0_sweep.csv', 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(['set', 'method', 'tau0', 'images', *SCORE_KEYS])
        for name, res in results.items():
            for method, curve in res['sweep'].items():
                for tau, s in sorted(curve.items(), key=lambda kv: float(kv[0])):
                    writer.writerow([name, method, tau, res['sweep_images'],
                                     *(f'{s[k]:.4f}' for k in SCORE_KEYS)])
    if any(res.get('crf_sweep') for res in results.values()):
        with open(out_dir / 'crf_sweep.csv', 'w', newline='') as stream:
            writer = csv.writer(stream)
            writer.writerow(['set', 'method', 'bilateral_srgb', 'bilateral_compat', 'images',
                             *SCORE_KEYS, 'tp', 'fp', 'fn'])
            for name, res in results.items():
                for method, points in res.get('crf_sweep', {}).items():
                    for point in points:
                        writer.writerow([name, method, f'{point["bilateral_srgb"]:g}',
                                         f'{point["bilateral_compat"]:g}', res['sweep_images'],
                                         *(f'{point[k]:.4f}' for k in SCORE_KEYS),
                                         point['tp'], point['fp'], point['fn']])
    if real is not None:
        with open(out_dir / 'real_photos.csv', 'w', newline='') as stream:
            writer = csv.DictWriter(stream, fieldnames=list(real_rows[0]))
            writer.writeheader()
            writer.writerows(real_rows)
    if negatives is not None and negative_rows:
        with open(out_dir / 'real_negatives.csv', 'w', newline='') as stream:
            writer = csv.DictWriter(stream, fieldnames=list(negative_rows[0]))
            writer.writeheader()
            writer.writerows(negative_rows)
    payload = {'info': info, 'sets': results, 'real_photos': real, 'real_negatives': negatives}
    (out_dir / 'results.json').write_text(json.dumps(payload, indent=1, default=str) + '\n')
    (out_dir / 'report.md').write_text(render_report(info, results, real, tau0, sweep,
                                                     negatives))


def render_negatives_table(negatives):
    """Return the plain-text false-positive table of the flowerless photographs."""
    width = max([16] + [len(m) for methods in negatives['sources'].values() for m in methods])
    lines = [f'{"source":14s} {"method":{width}s} {"images":>6s} {"marked":>8s} '
             f'{"flowers/img":>11s}']
    for source, methods in negatives['sources'].items():
        for method, s in methods.items():
            lines.append(f'{source:14s} {method:{width}s} {s["images"]:6d} '
                         f'{100 * s["marked_fraction"]:7.2f}% '
                         f'{s["false_flowers_per_image"]:11.2f}')
    return '\n'.join(lines)


def render_report(info, results, real, tau0, sweep, negatives=None):
    """Return the Markdown report: its sections in order, each from its own helper."""
    refinements = info.get('refinements', ['rgr'])
    lines = _run_section(info, tau0, refinements)
    lines += _segmentation_section(info, results)
    lines += _targets_section(results, refinements)
    lines += _counting_section(info, results)
    lines += _sweep_section(results, sweep, refinements)
    lines += _crf_sweep_section(info, results, tau0)
    lines += _overlays_section(results, refinements)
    lines += _real_photos_section(real)
    lines += _negatives_section(negatives)
    lines += _time_section(info)
    lines += _notes_section(info)
    return '\n'.join(lines)


def _run_section(info, tau0, refinements):
    """Return the title and the bullets that describe the run (command, model, data, methods)."""
    lines = [f'# Flower segmentation evaluation ({info["mode"]})', '']
    lines += [f'- Command: `{info["command"]}`',
              f'- Date (UTC): {info["date"]}; machine: {info["machine"]}; torch threads: '
              f'{info["torch_threads"]}; device: {info["device"]}',
              f'- Model: `{info["model"]}` (sha256 {info["model_sha256"][:16]}…)']
    if info.get('model_training'):
        lines.append(f'- Model training info: {info["model_training"]}')
    lines += [f'- Data: {info["data_description"]}',
              f'- τ0 = {tau0:g} (τB = {info["tau_b"]:g}, τF = 1.25·τ0), RGR Monte Carlo sets: '
              f'{info["n_sets"]}, RGR seed {info["rgr_seed"]}',
              f'- HSV-based baseline: {info["hsv_description"]}']
    if refinements != ['rgr']:
        lines.append('- Refinements compared (`--refinements`): ' + ', '.join(
            METHOD_NAMES[r] for r in refinements) + ('' if refinements else 'none') +
            ' (plus the CNN (fg > τ0) row, which is `none`)')
    uses_crf = bool(info.get('crf_sweep')) or any('densecrf' in r for r in refinements)
    if info.get('densecrf') and uses_crf:
        crf = info['densecrf']
        lines.append(
            f'- DenseCRF: Gaussian sxy {crf["gaussian_sxy"]:g} / compat '
            f'{crf["gaussian_compat"]:g}, bilateral sxy {crf["bilateral_sxy"]:g} / srgb '
            f'{crf["bilateral_srgb"]:g} / compat {crf["bilateral_compat"]:g}, '
            f'{crf["iterations"]} iterations, work scale {crf["work_scale"]:g}; mask '
            f'Q_fg > {crf["threshold"]:g} (`DenseCRFParams.threshold`, not τ0' + (
                '; CNN + RGR + DenseCRF starts from the RGR vote at τ0'
                if 'rgr+densecrf' in refinements else '') + ')')
    lines += ['- **Dataset figures are computed from TP/FP/FN summed over all pixels of all '
              'images of a set** (not means of per-image scores); per-image scores are in '
              '`per_image.csv`.', '']
    return lines


def _segmentation_section(info, results):
    """Return the Table 4 of each set, with the paper's rows for the paper's four sets."""
    lines = ["## Segmentation (the paper's Table 4 layout)", '',
             '| Dataset | Method | IoU | F1 | Recall | Precision |',
             '|---|---|---:|---:|---:|---:|']
    for name, res in results.items():
        first = True
        for method, m in res['methods'].items():
            label = f'*{name}* ({res["images"]})' if first else ''
            first = False
            lines.append(f'| {label} | {method} | ' + ' | '.join(
                _pct(m[k]) for k in SCORE_KEYS) + ' |')
        paper = PAPER_TABLE4.get(name)
        where = ' (real photos)' if info['mode'] == 'synthetic' else ''
        if paper:
            for pname in ('HSV-based', 'DeepLab+RGR'):
                lines.append(f'| | paper {pname}{where} | ' + ' | '.join(
                    f'{v:.1f}%' for v in paper[pname]) + ' |')
    lines.append('')
    return lines


def _targets_section(results, refinements):
    """Return each refinement's F1 against the paper, the HSV baseline and fg > τ0 (or [])."""
    if not (any(name in PAPER_TABLE4 for name in results) and refinements):
        return []
    several = len(refinements) > 1
    if several:
        lines = ['### Targets', '',
                 '| Dataset | Method | F1 | paper DeepLab+RGR F1 | ≥ paper | > HSV F1 | '
                 '≥ fg>τ0 F1 |', '|---|---|---:|---:|:-:|:-:|:-:|']
    else:
        label = REFINEMENT_LABELS[refinements[0]]
        lines = ['### Targets', '',
                 f'| Dataset | CNN+{label.replace(" + ", "+")} F1 | paper DeepLab+RGR F1 '
                 f'| ≥ paper | > HSV F1 | {label} ≥ fg>τ0 F1 |',
                 '|---|---:|---:|:-:|:-:|:-:|']
    for name, res in results.items():
        m = res['methods']
        paper_f1 = PAPER_TABLE4.get(name, {}).get('DeepLab+RGR', (None, None))[1]
        for refinement in refinements:
            f1 = m[METHOD_NAMES[refinement]]['f1']
            ok_paper = '–' if paper_f1 is None else (
                'yes' if 100 * f1 >= paper_f1 else 'no')
            ok_hsv = 'yes' if f1 > m['HSV-based']['f1'] else 'no'
            ok_thr = 'yes' if f1 >= m[METHOD_NAMES['cnn']]['f1'] else 'no'
            method = f' {METHOD_NAMES[refinement]} |' if several else ''
            lines.append(f'| {name} |{method} {_pct(f1)} | '
                         f'{"–" if paper_f1 is None else f"{paper_f1:.1f}%"} | {ok_paper} | '
                         f'{ok_hsv} (HSV {_pct(m["HSV-based"]["f1"])}) | {ok_thr} '
                         f'(fg>τ0 {_pct(m[METHOD_NAMES["cnn"]]["f1"])}) |')
    lines.append('')
    return lines


def _counting_section(info, results):
    """Return the count error table: true and predicted flowers, MAE and MAPE per method."""
    lines = ['## Counting (connected components, min area in pixels as stated)', '',
             'True count = connected components of the ground-truth mask with the same '
             'minimum area (touching flowers merge in the truth as in the prediction' +
             (', split by the distance-transform option' if info['split_touching'] else '') +
             '). MAPE is over images with at least one true flower.', '',
             '| Dataset | true flowers | Method | predicted | MAE (per image) | MAPE |',
             '|---|---:|---|---:|---:|---:|']
    for name, res in results.items():
        first = True
        for method, m in res['methods'].items():
            c = m['counts']
            lines.append(f'| {name if first else ""} | {c["true_total"] if first else ""} | '
                         f'{method} | {c["predicted_total"]} | {c["mae"]:.2f} | '
                         f'{_percent(c["mape_percent"])} |')
            first = False
    lines.append('')
    return lines


def _sweep_section(results, sweep, refinements):
    """Return the τ0 sweep (Fig. 10): its plot and the F1 of each method per τ0 (or [])."""
    if not sweep:
        return []
    any_res = next(iter(results.values()))
    sweep_text = ', '.join(f'{t:g}' for t in sorted(sweep))
    subset_text = ', '.join(f'{r["sweep_images"]} {n}' for n, r in results.items())
    refined_names = [METHOD_NAMES[r] for r in refinements]
    independent = any_res.get('sweep_tau0_independent', [])
    rerun = ', '.join(['thresholding'] + [
        REFINEMENT_LABELS[r] for r in refinements if METHOD_NAMES[r] not in independent])
    rerun = ' and '.join(rerun.rsplit(', ', 1))
    lines = ['## τ0 sweep (Fig. 10)', '',
             f'F1 of {", ".join(refined_names) or "no refinement"} (and of plain '
             f'thresholding fg > τ0) for τ0 in '
             f'{sweep_text}, on the first {subset_text} '
             f'images (network scores computed once per image, only {rerun} '
             f're-run; τF = 1.25·τ0 throughout).']
    if independent:
        lines[-1] += (f' {", ".join(independent)} does not depend on τ0: its mask is '
                      'Q_fg > `DenseCRFParams.threshold`, so its row repeats one value '
                      '(marked τ0-independent).')
    columns = sorted(any_res['sweep'][METHOD_NAMES['cnn']], key=float)
    lines += ['', '![τ0 sweep](tau0_sweep.png)', '',
              '| Dataset | Method | ' + ' | '.join(f'τ0={t}' for t in columns) + ' |',
              '|---|---|' + '---:|' * len(columns)]
    for name, res in results.items():
        for method, curve in res['sweep'].items():
            shown = method + (' (τ0-independent)'
                              if method in res.get('sweep_tau0_independent', []) else '')
            lines.append(f'| {name} | {shown} | ' + ' | '.join(
                _pct(curve[t]['f1']) for t in sorted(curve, key=float)) + ' |')
    lines.append('')
    return lines


def _crf_sweep_section(info, results, tau0):
    """Return the F1 grids of the DenseCRF bilateral kernel sweep, one per set and method."""
    if not any(res.get('crf_sweep') for res in results.values()):
        return []
    crf = info.get('densecrf') or {}
    subset_text = ', '.join(f'{r["sweep_images"]} {n}' for n, r in results.items())
    lines = ['## DenseCRF bilateral kernel sweep', '',
             'F1 (from summed TP/FP/FN, as above) for each bilateral colour width srgb × '
             f'bilateral weight compat, on the first {subset_text} images; the other CRF '
             f'weights as in the main table (bilateral sxy {crf.get("bilateral_sxy", 0):g}, '
             f'Gaussian sxy {crf.get("gaussian_sxy", 0):g} / compat '
             f'{crf.get("gaussian_compat", 0):g}, {crf.get("iterations", 0)} iterations), '
             f'τ0 = {tau0:g} for RGR where it is part of the method. All figures in '
             '`crf_sweep.csv`.', '']
    for name, res in results.items():
        for method, points in res.get('crf_sweep', {}).items():
            compats = sorted({p['bilateral_compat'] for p in points})
            srgbs = sorted({p['bilateral_srgb'] for p in points})
            f1 = {(p['bilateral_srgb'], p['bilateral_compat']): p['f1'] for p in points}
            lines += [f'{name}, {method} (F1):', '',
                      '| srgb | ' + ' | '.join(f'compat={c:g}' for c in compats) + ' |',
                      '|---:|' + '---:|' * len(compats)]
            for srgb in srgbs:
                lines.append(f'| {srgb:g} | ' + ' | '.join(
                    _pct(f1.get((srgb, c))) for c in compats) + ' |')
            lines.append('')
    return lines


def _overlays_section(results, refinements):
    """Return the overlay strips of every set, with their colour key."""
    strip_text = ' | '.join(['HSV-based', 'CNN fg > τ0'] +
                            [METHOD_NAMES[r] for r in refinements[:1]])
    lines = ['## Overlays', '', f'Each strip: {strip_text}. Colours as '
             "in the paper's figures: **blue = true positive (cyan on AppleB, whose background "
             "panel is blue, as in the paper's Fig. 7), red = false negative, magenta = false "
             'positive** (downscaled).', '']
    for name, res in results.items():
        for overlay in res['overlays']:
            lines += [f'![{name} {overlay}]({overlay})', '']
    return lines


def _real_photos_section(real):
    """Return the recall on the labelled real blossoms (all, held out, traced) or []."""
    if real is None:
        return []
    lines = ['## Real photographs (recall on labelled blossoms only)', '',
             f'{len(real["images"])} photographs from `{real["folder"]}` '
             f'({", ".join(real["via_files"])}, class "Blossom"), network scale '
             f'{real["scale"]:g}. The labels are sparse (many visible blossoms carry no '
             'polygon), so **precision, IoU and counts cannot be measured and are not '
             'reported**. A blossom counts as detected when at least '
             f'{100 * real["min_cover"]:.0f} % of its polygon is predicted. The predicted '
             'flower fraction of the image is shown so that a method marking everything '
             'cannot hide behind its recall.', '',
             '| Method | pixel recall in polygons | blossoms detected | predicted flower '
             'fraction of image |', '|---|---:|---:|---:|']
    lines += _recall_rows(real['summary'])
    lines.append('')
    if real.get('held_out'):
        lines += [f'Held out from training (`{real["held_out_via"]}`: '
                  f'{", ".join(real["held_out"])}; the training recipe cuts real blossoms '
                  'out of the other annotation files only):', '',
                  '| Method | pixel recall in polygons | blossoms detected | predicted flower '
                  'fraction of image |', '|---|---:|---:|---:|']
        lines += _recall_rows(real['summary_held_out'])
        lines.append('')
    if real.get('separation'):
        lines += _separation_lines(real['separation'])
    if real.get('traced_images'):
        lines += _traced_table(real)
    if real.get('looks'):
        lines += _looks_table(real['looks'])
    for overlay in real['overlays']:
        lines += [f'![{overlay}]({overlay})', '']
    return lines


def _recall_rows(summary):
    """Return the rows of a real-photo recall table, one per method of ``summary``."""
    return [f'| {method} | {_pct(s["pixel_recall"])} | {s["detected"]}/'
            f'{s["labelled"]} ({_pct(s["detected_fraction"])}) | '
            f'{_pct(s["mean_predicted_flower_fraction"])} |' for method, s in summary.items()]


def _separation_lines(separation):
    """Return how the counted flowers separate the labelled blossoms (all and held out)."""
    if separation['split_touching']:
        counting = f'touching flowers split at {separation["split_depth"]:g} px'
    elif separation['split_at_detections']:
        counting = "a region split at its separate CNN detections, the segmenter's default"
    else:
        counting = 'touching flowers not split'
    lines = [f'How the counting separates the labelled blossoms ({separation["method"]}, '
             f'{counting}; a counted region holds a blossom when it covers '
             f'{100 * separation["min_cover"]:.0f} % of it; unlabelled blossoms in the same '
             'region are not seen, so *alone* is an upper bound):', '',
             '| photographs | labelled blossoms | alone in their region | merged with another '
             'labelled one | split over two or more | in no region |',
             '|---|---:|---:|---:|---:|---:|']
    for group, label in (('all', 'all'), ('held_out', 'held out')):
        tally = separation.get(group)
        if tally:
            lines.append(f'| {label} | {tally["blossoms"]} | {tally["alone"]} | '
                         f'{tally["merged"]} | {tally["split"]} | {tally["missed"]} |')
    return lines + ['']


def _traced_table(real):
    """Return the F1, precision and recall on the traced pixels of the real photographs."""
    lines = [f'On the traced pixels of {len(real["traced_images"])} photographs '
             f'(`{real["traces_dir"]}`: the polygons as flower, background cells picked '
             'by eye: sky, soil, trunks, posts, leaves; everything else untraced), '
             'precision can be measured. Most background traces are open sky and '
             "soil, so this precision is an upper bound of the whole image's:", '',
             '| Method | photographs | F1 on traced pixels | precision | recall | '
             'background traces marked |', '|---|---:|---:|---:|---:|---:|']
    for group, label in (('summary', 'all'), ('summary_held_out', 'held out')):
        for method, s in real[group].items():
            if 'traced' in s:
                t = s['traced']
                lines.append(f'| {method} ({label}) | {t["images"]} | {_pct(t["f1"])} '
                             f'| {_pct(t["precision"])} | {_pct(t["recall"])} | '
                             f'{100 * t["background_marked"]:.2f} % |')
    lines.append('')
    return lines


def _looks_table(looks):
    """Return the recall and traced precision of the real photographs under each look."""
    refinement = METHOD_NAMES['cnn' if looks['refinement'] == 'none' else looks['refinement']]
    lines = [f'The same photographs under camera looks (`--real-looks`; {refinement}, '
             f'network scale {looks["scale"]:g}): where recall falls, the network has not '
             'learned that look.', '',
             '| look | what | pixel recall in polygons | blossoms detected | F1 on traced '
             'pixels | precision | predicted flower fraction of image |',
             '|---|---|---:|---:|---:|---:|---:|']
    for name, s in looks['looks'].items():
        traced = s['traced'] or {}
        lines.append(f'| {name} | {s["what"]} | {_pct(s["pixel_recall"])} | '
                     f'{s["detected"]}/{s["labelled"]} | {_pct(traced.get("f1"))} | '
                     f'{_pct(traced.get("precision"))} | '
                     f'{_pct(s["mean_marked_fraction"])} |')
    lines.append('')
    return lines


def _negatives_section(negatives):
    """Return the false positives on the flowerless real photographs, per source (or [])."""
    if negatives is None:
        return []
    lines = ['## Flowerless real photographs (false positives)', '',
             f'Every image in `{negatives["folder"]}` holds no flower, so every marked pixel '
             'and every counted flower is false. Network scale '
             f'{negatives["scale"]:g}; flowers counted as in the pipeline (components of at '
             f'least {negatives["min_flower_area"]} px).', '',
             '| Source | Method | images | marked pixels | false flowers per image |',
             '|---|---|---:|---:|---:|']
    for source, methods in negatives['sources'].items():
        for method, s in methods.items():
            lines.append(f'| {source} | {method} | {s["images"]} | '
                         f'{100 * s["marked_fraction"]:.2f} % | '
                         f'{s["false_flowers_per_image"]:.2f} |')
    lines.append('')
    if negatives['skipped']:
        lines += [f'Skipped {len(negatives["skipped"])} unreadable files: ' + '; '.join(
            f'`{e["path"]}` ({e["reason"]})' for e in negatives['skipped']), '']
    for overlay in negatives['overlays']:
        lines += [f'![{overlay}]({overlay})', '']
    return lines


def _time_section(info):
    """Return the total wall time and the seconds of each stage."""
    lines = ['## Time', '', f'Total wall time {info["seconds_total"]:.0f} s '
             f'({info["seconds_total"] / 60:.1f} min). Per stage (s):', '',
             '| Stage | seconds |', '|---|---:|']
    for stage, seconds in info['timings'].items():
        lines.append(f'| {stage} | {seconds:.1f} |')
    lines.append('')
    return lines


def _notes_section(info):
    """Return the run's notes (or [])."""
    if not info.get('notes'):
        return []
    return ['## Notes', ''] + [f'- {note}' for note in info['notes']] + ['']


def render_table(results):
    """Return a plain-text Table 4 for the terminal."""
    width = max([16] + [len(m) for res in results.values() for m in res['methods']])
    lines = [f'{"set":8s} {"method":{width}s} {"IoU":>7s} {"F1":>7s} {"recall":>7s} '
             f'{"prec.":>7s}']
    for name, res in results.items():
        for method, m in res['methods'].items():
            lines.append(f'{name:8s} {method:{width}s} ' + ' '.join(
                f'{100 * m[k]:6.1f}%' for k in SCORE_KEYS))
    return '\n'.join(lines)
