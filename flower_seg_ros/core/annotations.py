"""The label files of an annotation folder, as ``flower-seg annotate`` writes them.

A folder ``DIR`` of photographs is labelled in place::

    DIR/<stem>.<jpg|jpeg|png|tif|...>     the photograph
    DIR/masks/<stem>.png                  the full mask: uint8 0 / 255, the photo's size
    DIR/masks/<stem>.traces.png           the user's traces: uint8, the photo's size,
                                          0 = not traced, 1 = background, 2 = flower

A photograph with a mask is *labelled*; one with traces but no mask is *partly labelled*
(training treats its untraced pixels as "ignore"). Both files are written atomically (a
temporary file in ``masks/`` and :func:`os.replace`), so an interrupted save leaves either
the old file or the new one, never a torn one. This module is free of ROS and of the web
server. What the files are, where they lie and how they are read (by the page and by
training alike) is :mod:`flower_seg_ros.core.label_files`; this module writes them and tells
each photograph's status.
"""

from dataclasses import dataclass
import hashlib
import os
from pathlib import Path
import tempfile

import cv2
from flower_seg_ros.core.label_files import (
    image_size, LabelFileError, mask_path, MASKS_DIR, traces_path)
import numpy as np

#: Status of a photograph in the folder.
LABELLED, PARTLY_LABELLED, UNLABELLED, UNREADABLE = (
    'labelled', 'partly labelled', 'unlabelled', 'unreadable')


def encode_png(array, compression=1):
    """Return the PNG bytes of a uint8 2-D array (fast compression: masks compress well)."""
    ok, data = cv2.imencode('.png', np.ascontiguousarray(array, np.uint8),
                            [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise ValueError('could not encode the PNG')
    return data.tobytes()


def file_version(*paths):
    """Return a short digest of the contents of ``paths`` (a missing file counts as absent).

    Two readers that see the same version saw the same files: a save that names an older
    version than the one on disk was prepared from files someone else has replaced since.
    """
    digest = hashlib.sha1()
    for path in paths:
        try:
            data = Path(path).read_bytes()
        except FileNotFoundError:
            digest.update(b'absent;')
            continue
        digest.update(len(data).to_bytes(8, 'little'))
        digest.update(data)
    return digest.hexdigest()[:16]


def label_version(folder, stem):
    """Return :func:`file_version` of the mask and traces files of ``stem``."""
    return file_version(mask_path(folder, stem), traces_path(folder, stem))


def _temp_file(path, data):
    """Write ``data`` to a new temporary file beside ``path``; return its path.

    The data is flushed and synced before returning, so a later :func:`os.replace` publishes
    a complete file. On failure the temporary file is removed and the error raised.
    """
    handle, name = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(handle, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
    except BaseException:
        os.unlink(name)
        raise
    return Path(name)


def write_files_atomically(files, set_aside_first=()):
    """Replace several files, each atomically: all temporary files first, then the renames.

    ``files`` maps a path to its new bytes, or to ``None`` to leave that path alone. When
    writing any temporary file fails (a full disk, a file size limit) no target has been
    touched yet: the temporary files are removed and the :class:`OSError` raised. The
    paths in ``set_aside_first`` are renamed by :func:`set_aside` once every temporary file
    is complete, before the renames; their new names are returned.
    """
    temps = []
    try:
        for path, data in files.items():
            if data is not None:
                path = Path(path)
                path.parent.mkdir(parents=True, exist_ok=True)
                temps.append((_temp_file(path, data), path))
    except BaseException:
        for temp, _ in temps:
            temp.unlink(missing_ok=True)
        raise
    kept = [set_aside(path) for path in set_aside_first]
    for temp, path in temps:
        os.replace(temp, path)
    return kept


def set_aside(path):
    """Rename an unusable label file to ``<name>.bak`` (``.bak2``, ... if taken); return it.

    Used before a save replaces a file of the wrong size, so that nothing already on disk is
    lost: the ``.bak`` name matches no label pattern, so training ignores it.
    """
    path = Path(path)
    n = 1
    while True:
        target = path.with_name(path.name + ('.bak' if n == 1 else f'.bak{n}'))
        if not target.exists():
            os.replace(path, target)
            return target
        n += 1


@dataclass
class PhotoStatus:
    """What the folder holds for one photograph."""

    stem: str
    file: str  # the photo's file name
    status: str  # LABELLED, PARTLY_LABELLED, UNLABELLED or UNREADABLE
    message: str = ''  # why the photo is unreadable, or what is wrong with its label files
    height: int = 0
    width: int = 0


def photo_status(folder, stem, photo):
    """Return the :class:`PhotoStatus` of ``photo`` from the headers of its files.

    A label file of the wrong size or that cannot be decoded does not count (the status is
    then that of the other file) and ``message`` says what is wrong with it; a save replaces
    it after setting it aside (:func:`set_aside`).
    """
    try:
        height, width = image_size(photo)
    except LabelFileError as error:
        return PhotoStatus(stem, photo.name, UNREADABLE, str(error))
    problems, usable = [], {}
    for kind, path in (('mask', mask_path(folder, stem)), ('traces', traces_path(folder, stem))):
        if not path.is_file():
            continue
        try:
            file_shape = image_size(path)
        except LabelFileError as error:
            problems.append(f'{MASKS_DIR}/{path.name}: {error}')
            continue
        if file_shape != (height, width):
            problems.append(f'{MASKS_DIR}/{path.name} is {file_shape[1]}x{file_shape[0]} but the '
                            f'photo is {width}x{height}')
            continue
        usable[kind] = path
    status = (LABELLED if 'mask' in usable else
              PARTLY_LABELLED if 'traces' in usable else UNLABELLED)
    return PhotoStatus(stem, photo.name, status, '; '.join(problems), height, width)
