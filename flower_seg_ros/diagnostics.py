"""The segmenter's diagnostics, published as ``diagnostic_updater`` publishes them.

One ``diagnostic_msgs/DiagnosticArray`` on the absolute topic ``/diagnostics``, whatever the
node's namespace or remapping, where ``diagnostic_aggregator`` and ``rqt_robot_monitor``
listen; it holds one ``DiagnosticStatus`` named ``<node>: <task>``, diagnostic_updater's
naming with its ``use_fqn`` option: the fully qualified node name, so the segmenters of two
cameras (``/cam0/segmenter: flower segmentation``, ``/cam1/segmenter: flower segmentation``)
stay apart. ``hardware_id`` is ``none``, diagnostic_updater's value for what is no device.

The message is built here, not by ``diagnostic_updater.Updater``: PyPI has no
diagnostic_updater; the venv's only source for it is ``shared/ros/mapping-jazzy``, beside the
checkout and not part of it, whose installer builds tf2 and vision_msgs with CMake first. With
it the node, and so the demo on a fresh machine, would no longer run from ``requirements.txt``
alone.

Subscribers (the recorder, ``flower-seg bench-node``, the tests) share the topic with every
other node of the ROS domain: :func:`segmenter_values` picks the segmenter's statuses out.
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

#: The topic, absolute as diagnostic_updater's.
TOPIC = '/diagnostics'
#: The task name, the part of the status name after the node's.
TASK = 'flower segmentation'
#: ``hardware_id`` of the status: the node is no device.
HARDWARE_ID = 'none'
#: Levels by name.
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def status_name(node_name):
    """Return the status name of the segmenter whose fully qualified name is ``node_name``."""
    return f'{node_name}: {TASK}'


def format_value(value):
    """Return a diagnostics value as text (floats with 6 significant digits)."""
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def make_array(stamp, node_name, level, message, values):
    """Return the ``DiagnosticArray`` of one status of the segmenter ``node_name``.

    ``stamp`` is a ``builtin_interfaces/Time``, ``level`` one of :data:`OK`, :data:`WARN`,
    :data:`ERROR`, ``values`` a name -> value dict (values written by :func:`format_value`).
    """
    status = DiagnosticStatus(level=level, name=status_name(node_name), message=message,
                              hardware_id=HARDWARE_ID)
    status.values = [KeyValue(key=key, value=format_value(value))
                     for key, value in values.items()]
    array = DiagnosticArray(status=[status])
    array.header.stamp = stamp
    return array


def segmenter_values(msg, node_name=None, namespace=None):
    """Return the key -> value dicts of the segmenter statuses in a ``DiagnosticArray``.

    ``node_name`` (fully qualified, e.g. ``/cam0/segmenter``) keeps that node's only;
    ``namespace`` (e.g. ``/cam0`` or ``/``) keeps the segmenters in that namespace; neither
    keeps every status named ``...: flower segmentation``.
    """
    found = []
    for status in msg.status:
        node, separator, task = status.name.rpartition(': ')
        if not separator or task != TASK:
            continue
        if node_name is not None and node != node_name:
            continue
        if namespace is not None and (node.rpartition('/')[0] or '/') != namespace:
            continue
        found.append({kv.key: kv.value for kv in status.values})
    return found
