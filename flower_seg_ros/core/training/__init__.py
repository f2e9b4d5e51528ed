"""Training the flower network: the paper's recipe on rendered scenes and real pixels.

Modules, in the order the data flows through them:

* :mod:`.scenes` -- rendered scenes on disk (render cache) and in memory (:class:`SceneBank`);
* :mod:`.sources` -- real data: flowerless orchard tiles (:class:`NegativeBank`), blossom
  cut-outs, a user's labelled photographs;
* :mod:`.crops` -- the portraits (five scales, mirrored) and random crops;
* :mod:`.compositing` -- blossoms pasted onto real tiles, real pixels in rendered backgrounds;
* :mod:`.augmentation` -- flower tint, overcast light and the camera (albumentations);
* :mod:`.batches` -- deterministic ``batch_fn(step)`` for pretraining and the mixed
  fine-tuning batches;
* :mod:`.loop` -- optimiser groups, polynomial LR, checkpointed training phases;
* :mod:`.evaluation`, :mod:`.mining` -- measurements while training, hard-negative mining;
* :mod:`.recipe` -- :func:`run_recipe` (pretrain, surgery, fine-tune);
* :mod:`.fewshot` -- :func:`finetune_few_shot`: the recipe's fine-tuning continued on a
  user's labelled photographs, with a held-out check and a model card;
* :mod:`.adaptation` -- :func:`adapt_to_orchard`: self-training on a user's unlabelled
  photographs, with a model card; its pseudo-labels from the current weights in
  :mod:`.pseudo_labels`.
"""

from flower_seg_ros.core.training.adaptation import ADAPT_MIX, adapt_to_orchard, AdaptConfig
from flower_seg_ros.core.training.augmentation import augment_photometric
from flower_seg_ros.core.training.batches import (
    mixed_batches, portrait_batches, pretrain_batches)
from flower_seg_ros.core.training.compositing import (
    composite_blossoms, placement_map, replace_background, tile_statistics)
from flower_seg_ros.core.training.crops import (
    extract_portrait, MIN_FLOWER_PIXELS, portrait_index, PORTRAIT_SIZE, random_crop, SCALES)
from flower_seg_ros.core.training.evaluation import (
    calibrate_flower_bias, labelled_photo_scores, negative_scores, network_segmenter,
    thresholded_f1)
from flower_seg_ros.core.training.fewshot import (
    card_paths, few_shot_config, FEW_SHOT_MIX, finetune_few_shot, holdout_folds, write_card)
from flower_seg_ros.core.training.loop import (
    blossom_size_weights, IGNORE, Logger, make_optimizer, poly_lr, run_phase, set_trainable,
    to_batch, train_mode)
from flower_seg_ros.core.training.mining import HardNegativeMiner
from flower_seg_ros.core.training.pseudo_labels import PseudoLabelParams
from flower_seg_ros.core.training.recipe import (
    _finetune_steps, FINETUNE_SEED_BASE, fresh_head, PRETRAIN_SEED_BASE,
    RecipeConfig, run_recipe, SURGERY_KEEP, VAL_SEED_BASE)
from flower_seg_ros.core.training.scenes import (
    APPLEA_NET_SHAPE, default_scale_for, GOPRO_NET_SCALE, read_scene, render_cache,
    scene_net_shape, SceneBank)
from flower_seg_ros.core.training.sources import (
    Cutout, fruitcount_cutouts, load_labelled_bank, load_target, NegativeBank, partial_label_bank,
    synthetic_cutouts)

__all__ = [
    'ADAPT_MIX', 'adapt_to_orchard', 'AdaptConfig', 'PseudoLabelParams', 'APPLEA_NET_SHAPE',
    'augment_photometric', 'blossom_size_weights', 'calibrate_flower_bias', 'card_paths',
    'composite_blossoms', 'Cutout', 'default_scale_for', 'extract_portrait',
    'FEW_SHOT_MIX', 'few_shot_config', 'finetune_few_shot', 'FINETUNE_SEED_BASE',
    '_finetune_steps', 'fresh_head', 'fruitcount_cutouts', 'GOPRO_NET_SCALE',
    'HardNegativeMiner', 'holdout_folds', 'IGNORE', 'labelled_photo_scores',
    'load_labelled_bank', 'load_target', 'Logger',
    'make_optimizer', 'MIN_FLOWER_PIXELS', 'mixed_batches', 'negative_scores', 'NegativeBank',
    'network_segmenter', 'partial_label_bank', 'placement_map', 'poly_lr', 'portrait_batches',
    'portrait_index', 'PORTRAIT_SIZE', 'pretrain_batches', 'PRETRAIN_SEED_BASE', 'random_crop',
    'read_scene', 'RecipeConfig', 'render_cache', 'replace_background', 'run_phase',
    'run_recipe', 'SCALES', 'scene_net_shape', 'SceneBank', 'set_trainable',
    'SURGERY_KEEP', 'synthetic_cutouts', 'thresholded_f1', 'tile_statistics', 'to_batch',
    'train_mode', 'VAL_SEED_BASE', 'write_card',
]
