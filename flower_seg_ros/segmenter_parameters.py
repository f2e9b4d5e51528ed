"""The ``segmenter`` node's parameters: their defaults, descriptors and the config they make.

Each parameter but the node's own (``NODE_DEFAULTS``: weights file, device, input transport,
input size cap, choosing the scale from the frames) sets one field of
:class:`~flower_seg_ros.core.pipeline.PipelineConfig` (``CONFIG_FIELDS``); its default is
that field of ``PipelineConfig()`` (:func:`parameter_defaults`), and :func:`make_config` turns
the parameter values back into a config. ``DESCRIPTORS`` holds the keyword arguments of each
parameter's ``rcl_interfaces/ParameterDescriptor`` (description, range, read-only). A change of
one of ``REFINE_PARAMETERS`` only re-refines the last frame.
"""

import dataclasses

from flower_seg_ros.core.pipeline import PipelineConfig
from flower_seg_ros.core.refinement import METHODS, TAU_F_FACTOR
from rcl_interfaces.msg import FloatingPointRange, IntegerRange

# Parameters that only change refinement and counting: a change re-refines the last frame.
REFINE_PARAMETERS = ('tau0', 'tau_b', 'tau_f_factor', 'mc_sets', 'rgr_work_scale',
                     'refinement', 'crf_gaussian_sxy', 'crf_gaussian_compat',
                     'crf_bilateral_sxy', 'crf_bilateral_srgb', 'crf_bilateral_compat',
                     'crf_iterations', 'crf_work_scale', 'min_flower_area', 'split_touching',
                     'split_depth')


def _float_range(low, high):
    return [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]


def _int_range(low, high):
    return [IntegerRange(from_value=int(low), to_value=int(high), step=1)]


#: Parameter -> the PipelineConfig field it sets, as (part, field) with part '' for the config
#: itself: its default is that field of ``PipelineConfig()``, the shipped pipeline, and its
#: value goes back there (:func:`make_config`). ``tau_f_factor`` is ``RGRParams.tau_f / tau0``.
CONFIG_FIELDS = {
    'tau0': ('rgr', 'tau0'), 'tau_b': ('rgr', 'tau_b'), 'mc_sets': ('rgr', 'n_sets'),
    'rgr_work_scale': ('rgr', 'work_scale'), 'refinement': ('', 'refinement'),
    'crf_gaussian_sxy': ('densecrf', 'gaussian_sxy'),
    'crf_gaussian_compat': ('densecrf', 'gaussian_compat'),
    'crf_bilateral_sxy': ('densecrf', 'bilateral_sxy'),
    'crf_bilateral_srgb': ('densecrf', 'bilateral_srgb'),
    'crf_bilateral_compat': ('densecrf', 'bilateral_compat'),
    'crf_iterations': ('densecrf', 'iterations'), 'crf_work_scale': ('densecrf', 'work_scale'),
    'portrait_size': ('', 'portrait_size'), 'overlap': ('', 'overlap'), 'scale': ('', 'scale'),
    'min_flower_area': ('', 'min_flower_area'), 'split_touching': ('', 'split_touching'),
    'split_depth': ('', 'split_depth'),
}

#: Defaults of the parameters that are the node's own, not the pipeline's.
NODE_DEFAULTS = {'model_path': '', 'device': 'cpu', 'input_transport': 'raw',
                 'max_input_pixels': 20_000_000, 'auto_scale': False}

# name -> descriptor keyword arguments.
DESCRIPTORS = {
    'tau0': {
        'description': 'RGR seed threshold tau0 on the normalised flower score, in the open '
                       'interval (0, 1). Dynamic: a change applies to the next frame and '
                       're-refines and republishes the last frame at once.',
        'floating_point_range': _float_range(0.0, 1.0)},
    'tau_b': {
        'description': 'RGR background threshold tau_B: pixels with flower score below it are '
                       'background seeds.',
        'floating_point_range': _float_range(0.0, 1.0)},
    'tau_f_factor': {
        'description': 'RGR sure-foreground threshold tau_F as a multiple of tau0 '
                       '(tau_F = factor * tau0; the paper uses 1.25).',
        'floating_point_range': _float_range(1.0, 4.0)},
    'mc_sets': {
        'description': 'Number of Monte Carlo seed sets of RGR.',
        'integer_range': _int_range(1, 100)},
    'rgr_work_scale': {
        'description': 'Resolution RGR refines at, as a fraction of the image (1.0 = full '
                       'resolution as in the paper; 0.5 = the network resolution at scale 0.5, '
                       'about 4x faster). Votes are resized back to the image.',
        'floating_point_range': _float_range(0.05, 1.0)},
    'refinement': {
        'description': 'Refinement of the flower scores: rgr (the paper, Monte Carlo region '
                       'growing), densecrf (fully connected CRF on the softmax), rgr+densecrf '
                       '(the CRF on the RGR mean vote) or none (score > tau0). Dynamic: '
                       're-refines and republishes the last frame.',
        'additional_constraints': 'one of ' + ', '.join(METHODS)},
    'crf_gaussian_sxy': {
        'description': 'DenseCRF smoothness kernel: spatial standard deviation in image pixels.',
        'floating_point_range': _float_range(0.1, 50.0)},
    'crf_gaussian_compat': {
        'description': 'DenseCRF smoothness kernel weight (Potts compatibility); 0 = off.',
        'floating_point_range': _float_range(0.0, 100.0)},
    'crf_bilateral_sxy': {
        'description': 'DenseCRF appearance kernel: spatial standard deviation in image '
                       'pixels.',
        'floating_point_range': _float_range(1.0, 500.0)},
    'crf_bilateral_srgb': {
        'description': 'DenseCRF appearance kernel: colour standard deviation in 8-bit RGB '
                       'units.',
        'floating_point_range': _float_range(0.5, 255.0)},
    'crf_bilateral_compat': {
        'description': 'DenseCRF appearance kernel weight (Potts compatibility); 0 = off.',
        'floating_point_range': _float_range(0.0, 100.0)},
    'crf_iterations': {
        'description': 'DenseCRF mean-field iterations.',
        'integer_range': _int_range(1, 50)},
    'crf_work_scale': {
        'description': 'Resolution the DenseCRF runs at, as a fraction of the image (1.0 = '
                       'full resolution; 0.5 about 4x faster); the kernel widths scale with it '
                       'and the marginal is resized back.',
        'floating_point_range': _float_range(0.05, 1.0)},
    'portrait_size': {
        'description': 'Portrait side r in network pixels (after scaling).',
        'integer_range': _int_range(16, 2048)},
    'overlap': {
        'description': 'Portrait overlap s, the fraction of each neighbour covered, in [0, 0.5).',
        'floating_point_range': _float_range(0.0, 0.5)},
    'scale': {
        'description': 'Linear factor from image pixels to network pixels (0.5 for 2704x1520 '
                       'vehicle frames, 0.25 for 5184x3456).',
        'floating_point_range': _float_range(0.01, 4.0)},
    'auto_scale': {
        'description': 'Choose scale from the frames, as flower-seg segment --scale auto does: '
                       'the next frames are segmented at probe scales 0.25, 0.5 and 1.0 until '
                       'one shows enough flowers; scale is then set so that their blossoms are '
                       'about 40 network px across (ros2 param get shows it). Setting it true '
                       'again probes again; false, or a scale set meanwhile, keeps the scale.'},
    'min_flower_area': {
        'description': 'Minimum connected-component area (image pixels) counted as a flower.',
        'integer_range': _int_range(1, 10_000_000)},
    'split_touching': {
        'description': 'Split touching flowers (distance-transform peaks) when counting.'},
    'split_depth': {
        'description': 'With split_touching: pixels a distance-transform peak must rise above '
                       'the saddle to its neighbour to count as a flower of its own, > 0 '
                       '(smaller splits more).',
        'floating_point_range': _float_range(0.0, 100.0)},
    'model_path': {
        'description': 'Network weights file; empty = the weights shipped with the package.',
        'read_only': True},
    'device': {
        'description': 'Torch device for the network, e.g. cpu or cuda:0.',
        'read_only': True},
    'input_transport': {
        'description': 'raw: subscribe image (sensor_msgs/Image); compressed: subscribe '
                       'image/compressed (sensor_msgs/CompressedImage, JPEG or PNG).',
        'additional_constraints': 'one of raw, compressed',
        'read_only': True},
    'max_input_pixels': {
        'description': 'Frames with more pixels (height x width) are skipped and counted as bad.',
        'integer_range': _int_range(1, 1_000_000_000)},
}


def parameter_defaults(config=None):
    """Return the parameters' defaults: ``config``'s fields (default ``PipelineConfig()``).

    Typed as ROS declares them: a float for a parameter with a floating-point range, an int
    for one with an integer range.
    """
    config = PipelineConfig() if config is None else config
    values = {}
    for name, (part, field) in CONFIG_FIELDS.items():
        values[name] = getattr(getattr(config, part) if part else config, field)
    rgr = config.rgr
    values['tau_f_factor'] = TAU_F_FACTOR if rgr.tau_f is None else rgr.tau_f / rgr.tau0
    values.update(NODE_DEFAULTS)
    for name, descriptor in DESCRIPTORS.items():
        if 'floating_point_range' in descriptor:
            values[name] = float(values[name])
        elif 'integer_range' in descriptor:
            values[name] = int(values[name])
    return {name: values[name] for name in DESCRIPTORS}


# name -> (default, descriptor keyword arguments); config/segmenter.yaml repeats the defaults.
PARAMETERS = {name: (default, DESCRIPTORS[name])
              for name, default in parameter_defaults().items()}


def make_config(values):
    """Return the PipelineConfig of the parameter ``values``: ``PipelineConfig()`` changed.

    ValueError (the message starts with the field's name) for an invalid value.
    """
    defaults = PipelineConfig()
    changes = {'': {}, 'rgr': {}, 'densecrf': {}}
    for name, (part, field) in CONFIG_FIELDS.items():
        kind = type(PARAMETERS[name][0])
        changes[part][field] = kind(values[name])
    changes['rgr']['tau_f'] = float(values['tau_f_factor']) * changes['rgr']['tau0']
    return dataclasses.replace(
        defaults, rgr=dataclasses.replace(defaults.rgr, **changes['rgr']),
        densecrf=dataclasses.replace(defaults.densecrf, **changes['densecrf']),
        **changes[''])
