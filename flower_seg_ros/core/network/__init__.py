"""The flower network: its architecture, its weights files and the scorer that runs it.

* :mod:`.model`: :class:`FlowerNet` (an EfficientNet-Lite encoder with an atrous
  DeepLabv3+-style head), network surgery, the input normalisation and a FLOP counter;
* :mod:`.weights`: the weights files (:func:`save_flower_net`, :func:`load_flower_net`, the
  shipped :func:`default_model_path`) and the ImageNet weights of the encoders;
* :mod:`.scorer`: :class:`TorchPortraitScorer`, the pipeline's network stage, with the frozen
  TorchScript copy it scores with on the CPU and the thread policy.

The public names of the three are re-exported here: ``from flower_seg_ros.core import network``
then ``network.load_flower_net(...)``.
"""

from flower_seg_ros.core.network.model import (
    ASPP, BN_EPS, BN_MOMENTUM, count_flops, DEFAULT_ARCH, EfficientNetLite, EfficientNetLite0,
    EfficientNetLite2, encoder_spec, ENCODERS, FlowerNet, IMAGENET_MEAN, IMAGENET_STD,
    LITE0_STAGES, LITE2_STAGES, MBConvBlock, normalise_batch, stride4_end, surgery)
from flower_seg_ros.core.network.scorer import (
    CPU_FROZEN_BATCH, default_num_threads, freeze_for_cpu, TorchPortraitScorer)
from flower_seg_ros.core.network.weights import (
    build_flower_net, default_model_path, imagenet_weights_path, load_flower_net,
    load_imagenet_encoder, model_file_sha256, ModelFileError, save_flower_net)

__all__ = [
    'ASPP', 'BN_EPS', 'BN_MOMENTUM', 'build_flower_net', 'count_flops', 'CPU_FROZEN_BATCH',
    'DEFAULT_ARCH', 'default_model_path', 'default_num_threads', 'EfficientNetLite',
    'EfficientNetLite0', 'EfficientNetLite2', 'encoder_spec', 'ENCODERS', 'FlowerNet',
    'freeze_for_cpu', 'IMAGENET_MEAN', 'IMAGENET_STD', 'imagenet_weights_path', 'LITE0_STAGES',
    'LITE2_STAGES', 'load_flower_net', 'load_imagenet_encoder', 'MBConvBlock',
    'model_file_sha256', 'ModelFileError', 'normalise_batch', 'save_flower_net', 'stride4_end',
    'surgery', 'TorchPortraitScorer',
]
