"""RGR seeded by a user's traces, and blob toggling: the corrections of the annotation page.

FreeLabel (Dias et al., WACV 2019) grows a user's freehand traces into a mask by RGR. Here
the traces are combined with the model's scores: a traced flower pixel gets the score 1 (so
it is a sure-flower ``R_F`` seed and votes flower), a traced background pixel the score 0
(a sure-background seed that votes background), and the network's normalised score ``S``
fills every untraced pixel. :func:`~flower_seg_ros.core.refinement.rgr.refine_rgr` then
grows clusters across colour-homogeneous areas, so a cluster that a trace mostly covers
takes the trace's label and the rest follow the model. Traced pixels are forced to their
label in the result: whatever the growth did, what the user painted is what is saved.
"""

import math

import cv2
# The trace values of the label files (0 not traced, 1 background, 2 flower).
from flower_seg_ros.core.label_files import TRACE_BACKGROUND, TRACE_FLOWER
from flower_seg_ros.core.refinement.rgr import refine_rgr, RGRParams, RGRResult
from flower_seg_ros.core.validation import check_rgb_image, check_score_map
import numpy as np

#: Default working size of :func:`refine_seeded`: RGR runs on at most this many pixels
#: (x0.41 for a 5184x3456 photograph; growth costs about the working pixel count).
WORK_PIXELS = 3.0e6
#: Monte Carlo sets of the annotation page's RGR (the paper's 10 cost 2.5x the time; with
#: traces as sure seeds the vote needs fewer draws to settle).
REFINE_SETS = 4


def work_scale_for(shape, work_pixels=WORK_PIXELS):
    """Return the RGR ``work_scale`` that brings an image of ``shape`` to ``work_pixels``.

    1 (full resolution) for images up to ``work_pixels``; 0.41 for 5184x3456 at the default.
    """
    pixels = float(shape[0]) * float(shape[1])
    return min(1.0, math.sqrt(work_pixels / pixels)) if pixels > 0 else 1.0


def _check_traces(traces, shape):
    if not isinstance(traces, np.ndarray) or traces.shape != tuple(shape[:2]):
        got = getattr(traces, 'shape', type(traces).__name__)
        raise ValueError(f'traces: expected a {shape[0]}x{shape[1]} array, got {got}')
    if traces.dtype != np.uint8:
        raise ValueError(f'traces: expected uint8 values 0 / 1 / 2, got {traces.dtype}')
    if traces.max(initial=0) > TRACE_FLOWER:
        raise ValueError(f'traces: values must be 0, 1 or 2, got up to {traces.max()}')


def refine_seeded(image, fg_score, traces, params=None, timings=None):
    """Refine the model's scores with the user's traces as sure seeds.

    Parameters
    ----------
    image : (H, W, 3) ndarray of uint8
        The RGB photograph.
    fg_score : (H, W) ndarray of float
        The network's normalised flower score ``S`` in [0, 1].
    traces : (H, W) ndarray of uint8
        0 = not traced, 1 = background trace, 2 = flower trace.
    params : RGRParams, optional
        RGR parameters; by default the paper's with ``REFINE_SETS`` sets and ``work_scale``
        from :func:`work_scale_for` (full resolution up to 3 megapixels).
    timings : dict, optional
        Receives seconds per stage (``seed`` and those of
        :func:`~flower_seg_ros.core.refinement.rgr.refine_rgr`).

    Returns
    -------
    result : RGRResult
        ``mask`` is True on every flower trace and False on every background trace;
        ``mean_vote`` is 1 and 0 there.

    Raises
    ------
    ValueError
        If an argument has the wrong shape, type or range; the message names it.
    """
    check_rgb_image(image, 'image')
    check_score_map(fg_score, shape=image.shape, name='fg_score', unit_interval=True)
    _check_traces(traces, image.shape)
    if params is None:
        params = RGRParams(n_sets=REFINE_SETS, work_scale=work_scale_for(image.shape))
    if not isinstance(params, RGRParams):
        raise ValueError(f'params: expected RGRParams, got {type(params).__name__}')
    clock = cv2.getTickCount()
    flower = traces == TRACE_FLOWER
    background = traces == TRACE_BACKGROUND
    seeded = np.array(fg_score, dtype=np.float32)
    seeded[flower] = 1.0
    seeded[background] = 0.0
    if timings is not None:
        timings['seed'] = (cv2.getTickCount() - clock) / cv2.getTickFrequency()
    result = refine_rgr(image, seeded, params, timings)
    mask, mean_vote = result.mask, result.mean_vote
    mask[flower] = True
    mask[background] = False
    mean_vote[flower] = 1.0
    mean_vote[background] = 0.0
    return RGRResult(mask=mask, mean_vote=mean_vote, spread=result.spread)


def toggle_blob(mask, point, fg_score=None, candidate_score=0.1, max_fraction=0.05):
    """Turn the blob under ``point`` off, or a nearby candidate blob on.

    Parameters
    ----------
    mask : (H, W) ndarray of bool
        The current mask (not modified).
    point : (int, int)
        ``(x, y)`` in image pixels.
    fg_score : (H, W) ndarray of float, optional
        The model's score; needed to turn a blob on.
    candidate_score : float
        On a background pixel the blob turned on is the 8-connected component of
        ``S > candidate_score`` (the model's weakest evidence, RGR's ``tau_b``) around it,
        minus pixels already in the mask.
    max_fraction : float
        A candidate larger than this fraction of the image is refused: that is no blob but
        the model's wide uncertain area, better painted with the flower brush.

    Returns
    -------
    new_mask : (H, W) ndarray of bool or None
        The toggled mask, or ``None`` when there is nothing to toggle at ``point``.
    turned_on : bool
        Whether pixels were added (else removed).
    changed : int
        How many pixels changed.
    """
    height, width = mask.shape
    x, y = (int(v) for v in point)
    if not (0 <= x < width and 0 <= y < height):
        raise ValueError(f'point: ({x}, {y}) lies outside the {width}x{height} image')
    if mask[y, x]:
        region = mask.astype(np.uint8)
        turned_on = False
    else:
        if fg_score is None or fg_score[y, x] <= candidate_score:
            return None, True, 0
        region = ((fg_score > candidate_score) & ~mask).astype(np.uint8)
        turned_on = True
    # floodFill labels the component in a (H+2)x(W+2) mask; 8-connected (flags 8).
    filled = np.zeros((height + 2, width + 2), np.uint8)
    cv2.floodFill(region, filled, (x, y), 2, loDiff=0, upDiff=0,
                  flags=8 | cv2.FLOODFILL_MASK_ONLY | (1 << 8))
    blob = filled[1:-1, 1:-1].astype(bool)
    changed = int(blob.sum())
    if turned_on and changed > max_fraction * height * width:
        return None, True, 0
    new_mask = mask.copy()
    new_mask[blob] = turned_on
    return new_mask, turned_on, changed
