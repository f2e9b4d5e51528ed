"""What the ``flower-seg`` sub-commands share: bag and Ray runs, evaluation sets and reports.

The modules of :mod:`flower_seg_ros.tools` are the sub-commands (``HELP``, ``add_arguments``,
``run``); the modules here are their library and never import a sub-command module:

* :mod:`.segment_images`: ``flower-seg segment IMAGE...``, here or on Ray;
* :mod:`.segment_bags`: ``flower-seg segment BAG... --topic T``, here or on Ray;
* :mod:`.bag_chunks`: a camera topic cut into chunks of frames, and one chunk segmented;
* :mod:`.bag_io`: rosbag2 input (camera topics) and result bags;
* :mod:`.ray_pool`: units of work (images, chunks) on the actors of a Ray cluster, retried
  when they fail;
* :mod:`.overlays`: the overlay images of ``segment`` and ``evaluate``;
* :mod:`.evaluate_tables`, :mod:`.evaluate_sets`, :mod:`.evaluate_real`,
  :mod:`.evaluate_report`, :mod:`.evaluate_photos`: the Table 4 run, its sets, real-photo
  measurements and report, and the before/after table of ``flower-seg evaluate``;
* :mod:`.fuzz_segmenter`, :mod:`.fuzz_mapper` (its messages :mod:`.fuzz_mapper_messages`),
  :mod:`.fuzz_bags`: the three targets of ``flower-seg fuzz``, and :mod:`.fuzz_harness`, what
  they share (checks, node processes, this process's ROS node);
* :mod:`.map_replay`, :mod:`.map_restart`: the phases of ``flower-seg bench-map-node`` (the
  replay soak; the SIGKILL restart runs and the mapper soak), and :mod:`.map_node_harness`,
  what they share (node processes, this process's ROS end, RSS figures);
* :mod:`.ros_domain`: the environment of a ROS process on a domain of its own over loopback
  Fast DDS (``bench-node``, ``bench-map-node``, ``fuzz``), and its RSS.
"""
