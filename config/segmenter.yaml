# Parameters of the segmenter node (flower_seg_ros/segmenter_node.py); the values below are the
# node's built-in defaults, which are the core's: PipelineConfig() in flower_seg_ros/core/
# pipeline.py (test/test_segmenter_config.py checks that this file agrees). Use:
#   ros2 run flower_seg_ros segmenter --ros-args --params-file config/segmenter.yaml
# '/**' applies the block to the node whatever its name or namespace.
/**:
  ros__parameters:
    # RGR and counting (dynamic: a change re-refines and republishes the last frame at once)
    tau0: 0.3              # seed threshold on the normalised flower score, in (0, 1)
    tau_b: 0.1             # background threshold tau_B
    tau_f_factor: 1.25     # tau_F = tau_f_factor * tau0
    mc_sets: 10            # Monte Carlo seed sets
    rgr_work_scale: 0.5    # RGR resolution as a fraction of the image (1.0 = full, as the paper)
    min_flower_area: 30    # image pixels; smaller components are not counted
    split_touching: false  # split touching flowers when counting
    split_depth: 2.0       # px a distance peak must rise above its saddle to split (smaller splits more)
    # Refinement method (dynamic, re-refines): rgr (the paper's), densecrf, rgr+densecrf (the
    # default: chosen on real photographs, see docs/evaluation.md#choosing-the-refinement), or
    # none (score > tau0); the DenseCRF weights below (dynamic, re-refine)
    refinement: rgr+densecrf
    crf_gaussian_sxy: 3.0      # smoothness kernel width, image pixels
    crf_gaussian_compat: 3.0   # smoothness kernel weight, 0 = off
    crf_bilateral_sxy: 80.0    # appearance kernel width, image pixels
    crf_bilateral_srgb: 8.0    # appearance kernel colour width, 8-bit RGB units
    crf_bilateral_compat: 10.0  # appearance kernel weight, 0 = off
    crf_iterations: 5          # mean-field iterations
    crf_work_scale: 0.25       # CRF resolution as a fraction of the image
    # Scoring (dynamic: applies from the next frame)
    portrait_size: 321     # portrait side r, network pixels
    overlap: 0.1           # portrait overlap s, in [0, 0.5)
    scale: 0.5             # image -> network pixels; 0.5 for 2704x1520 vehicle frames
    auto_scale: false      # true: choose scale from the next frames with flowers (probes)
    max_input_pixels: 20000000  # larger frames are skipped and counted as bad
    # Read-only (start-up only)
    model_path: ''         # empty = weights shipped with the package
    device: cpu            # torch device, e.g. cpu or cuda:0
    input_transport: raw   # raw: subscribe image; compressed: image/compressed (JPEG/PNG)
    # Input QoS (sensor data: best effort, keep last 1) can be overridden at start-up. The key
    # holds the fully qualified topic name, after namespace and remapping; in the root
    # namespace:
    # qos_overrides./image.subscription.reliability: reliable
    # qos_overrides./image.subscription.depth: 1
    # under -r __ns:=/cam0 (with input_transport compressed: /cam0/image/compressed):
    # qos_overrides./cam0/image.subscription.reliability: reliable
