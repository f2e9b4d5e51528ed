"""The numbers and names of the shipped pipeline, importable without numpy.

:class:`~flower_seg_ros.core.pipeline.PipelineConfig` is built from them (``PipelineConfig()``
is the shipped pipeline, what the ``segmenter`` node runs by default); the command line builds
its options from them (``flower_seg_ros/tools/options.py``) without importing the pipeline, so
``flower-seg --help`` stays fast.
"""

#: The refinement methods (:func:`flower_seg_ros.core.refinement.refine`): the paper's RGR, a
#: fully connected CRF on the softmax, the CRF on RGR's mean vote, plain ``S > tau0``.
METHODS = ('rgr', 'densecrf', 'rgr+densecrf', 'none')

#: Image -> network pixels (2704x1520 vehicle frames; 0.75-1.5 for phone photos, by their
#: blossoms' size; 0.25 for 5184x3456 photographs).
DEFAULT_SCALE = 0.5

#: The shipped refinement: RGR, then the CRF on its mean vote (chosen on real photographs:
#: ``docs/evaluation.md#choosing-the-refinement``).
DEFAULT_REFINEMENT = 'rgr+densecrf'

#: Flower counting (:func:`flower_seg_ros.core.counting.count_flowers`): a distance-transform
#: maximum must rise this many pixels above the saddle to its neighbour to count as a flower
#: of its own when touching flowers are split (``split_touching``).
DEFAULT_SPLIT_DEPTH = 2.0

#: RGR's and the CRF's working resolutions as factors of ``scale`` (capped at 1), see
#: :func:`refinement_work_scales`: at the default scale 0.5, RGR at 0.5 (the network's level of
#: detail) and the CRF at 0.25 (measured to refine the real photographs as well as at 0.5 in a
#: third of the time: ``docs/evaluation.md``).
RGR_WORK_SCALE_PER_SCALE = 1.0
CRF_WORK_SCALE_PER_SCALE = 0.5


def refinement_work_scales(scale):
    """Return the ``(rgr, crf)`` work scales that follow a network ``scale``, each at most 1.

    They keep the refinement at the network's level of detail: a 5184x3456 photograph at scale
    0.25 is refined at as many pixels per flower as a 2704x1520 frame at 0.5. At
    :data:`DEFAULT_SCALE` they are the shipped ones (``PipelineConfig()``'s).
    """
    return (min(1.0, RGR_WORK_SCALE_PER_SCALE * scale),
            min(1.0, CRF_WORK_SCALE_PER_SCALE * scale))


#: Where the refinement follows the scale, the CRF's appearance kernel (``bilateral_sxy``,
#: image pixels) narrows with it as ``(DEFAULT_SCALE / scale) ** 0.5``: a finer scale means
#: smaller blossoms in the image, and an 80 px kernel around a 20 px blossom lets the sky,
#: grass or pale bark about it outvote it. On validation mixes of real blossoms on flowerless
#: real tiles, 29 px blossoms at scale 1.5 gained 3.3 points of F1 and 43 px ones at 1.0 kept
#: theirs (power 1: +3.7 and -1.5); docs/evaluation.md#cameras-and-scale.
CRF_BILATERAL_SXY_SCALE_POWER = 0.5


def following_bilateral_sxy(bilateral_sxy, scale):
    """Return the CRF's appearance width for a network ``scale``, as the refinement follows it.

    ``bilateral_sxy`` (image px) is the width at the default scale;
    ``bilateral_sxy * (DEFAULT_SCALE / scale) ** CRF_BILATERAL_SXY_SCALE_POWER``: unchanged at
    :data:`DEFAULT_SCALE`, ``1 / sqrt(2)`` of it at twice that scale.
    """
    return bilateral_sxy * (DEFAULT_SCALE / scale) ** CRF_BILATERAL_SXY_SCALE_POWER


#: The bloom map's defaults (:class:`~flower_seg_ros.core.bloom_map.mapper.BloomMapper`, the
#: ``bloom_mapper`` node's parameters, ``flower-seg map``'s options).
BLOOM_MAP_GATE = 0.05               # m: a detection this close to a landmark is that flower
BLOOM_MAP_ROW_OFFSET = 1.5          # m: camera to canopy when no trees file gives the row
BLOOM_MAP_MAX_TREE_DISTANCE = 1.5   # m: a landmark farther from every trunk is on no tree
BLOOM_MAP_MIN_OBSERVATIONS = 1      # frames that must see a landmark before it counts
BLOOM_MAP_GRID_RESOLUTION = 0.25    # m: cell of the bloom-density grid
#: A flower seen in fewer than this share of the frames whose view holds it counts as that
#: share of a flower (a piece of a flower that other frames saw whole, as another landmark);
#: 0 counts every landmark as one. On simulated rows it holds the network's per-tree counts
#: within a few points from 0.5 to 2 Hz (docs/bloom-map.md#measured).
BLOOM_MAP_MIN_SUPPORT = 0.5
#: px: a flower this close to the image's edge is not counted as in that frame's view.
BLOOM_MAP_VIEW_MARGIN = 20
#: Frames whose detections the map holds to replace them when they come again (a frame the
#: segmenter republishes, one resent after a restart); older ones are sealed into their
#: flowers, so memory grows with the flowers, not the frames. 200 frames = 100 s at 2 Hz.
BLOOM_MAP_KEEP_FRAMES = 200
#: How the segmenter counts for a map (``bloom_map.launch.py``, ``flower-seg map``,
#: ``bench-map``): touching flowers split at 0.25 px. On three simulated 20-tree rows, with
#: the map's BLOOM_MAP_MIN_SUPPORT, the shipped network's per-tree R² was 0.89-0.92 against
#: 0.81-0.85 at 0.5 px, and the counts 94.5-100.1 % of the truth from 0.5 to 2 Hz
#: (docs/bloom-map.md#measured); the per-frame default stays unsplit, the way the
#: evaluations were measured.
BLOOM_MAP_SPLIT_TOUCHING = True
BLOOM_MAP_SPLIT_DEPTH = 0.25
#: The CRF's colour width for a map (the same three): 13, where a frame's pixels use 8
#: (``DenseCRFParams``). The narrower width marks more of each cluster; on the simulated rows
#: it counted closer to the truth in total but per tree worse: MAPE 15.9-16.1 % at 13 against
#: 17.4-19.0 % at 8 at 0.5-2 Hz (docs/bloom-map.md#measured).
BLOOM_MAP_CRF_BILATERAL_SRGB = 13.0

#: The teacher views ``flower-seg adapt`` can label with
#: (:func:`flower_seg_ros.core.training.pseudo_labels.teacher_views`), and those it takes by
#: default; ``finer`` (the photograph enlarged 1.5 times) costs about half as much labelling
#: time again (docs/fine-tuning.md#what-adapting-did-on-an-orchard-the-weights-had-not-seen).
ADAPT_VIEWS = ('identity', 'mirror', 'exposure', 'finer')
ADAPT_DEFAULT_VIEWS = ('identity', 'mirror', 'exposure')
#: ``flower-seg adapt``'s budget of the whole run (minutes), its teacher -> student rounds and
#: the most optimiser steps a round takes
#: (:class:`~flower_seg_ros.core.training.adaptation.AdaptConfig`).
ADAPT_MINUTES = 20.0
ADAPT_ROUNDS = 2
ADAPT_STEPS = 400
#: The guard against self-training's runaway ("everything is flower"): the adapted weights may
#: mark at most this many times the share of the photographs that the base weights mark. 5
#: rather than 2: for a base blind to most of the photographs' blossoms (FruitCount) and for
#: rendered young trees adapted at a coarser scale than the one they are segmented at, 2 held
#: the default pipeline's F1 at 45.5 and 74.6 %, and 5 gave 76.1 and 84.2 %, flowerless tiles
#: at most 0.18 % (docs/fine-tuning.md#how-far-the-adapted-weights-may-grow).
ADAPT_MAX_GROWTH = 5.0
