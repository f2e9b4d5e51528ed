"""What the annotation server does for one folder of photographs, free of HTTP.

:class:`Workspace` lists the folder, scores each photograph once with the network (the fused
flower score ``S`` is kept in a small least-recently-used cache, and the next photograph of
the list is scored in the background, so that Refine only runs the seeded RGR), refines with
the user's traces (:func:`~flower_seg_ros.core.refinement.seeded.refine_seeded`), toggles
blobs and saves the label files (:mod:`flower_seg_ros.core.annotations`, read through
:mod:`flower_seg_ros.core.label_files`).

The page draws at a display resolution (the photograph's longest side at most
``display_side`` pixels, so that a 5184x3456 photograph stays smooth to zoom and paint) and
sends its traces at that resolution; the server scales them to the photograph's size with
nearest-neighbour sampling. Masks travel at full resolution as PNG (a binary mask of a
5184x3456 photograph compresses to a few hundred kilobytes), so what is saved is exactly
what RGR and the toggles made.
"""

from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
import gzip
import threading
import time
import zlib

import cv2
from flower_seg_ros.core import annotations as files, label_files as labels
from flower_seg_ros.core.refinement.rgr import RGRParams
from flower_seg_ros.core.refinement.seeded import (
    refine_seeded, REFINE_SETS, toggle_blob, WORK_PIXELS, work_scale_for)
import numpy as np

#: Longest side of the display copy of a photograph, in pixels.
DISPLAY_SIDE = 2560
#: Photographs whose scores stay in memory (each costs 7 bytes per pixel: RGB + float32 S).
SCORE_CACHE_SIZE = 3
#: Colours of the traces in the page (RGB): background cyan, flower magenta.
TRACE_COLOURS = {labels.TRACE_BACKGROUND: (0, 229, 255), labels.TRACE_FLOWER: (255, 0, 255)}


class AnnotationError(Exception):
    """A request the server refuses; ``status`` is the HTTP status, the text is for the user."""

    def __init__(self, status, message):
        super().__init__(message)
        self.status = status
        self.message = message


def display_shape(shape, display_side=DISPLAY_SIDE):
    """Return the (height, width) of the display copy of an image of ``shape``."""
    height, width = shape[:2]
    scale = min(1.0, display_side / max(height, width))
    return max(1, int(round(height * scale))), max(1, int(round(width * scale)))


def mask_png(mask):
    """Return a bool mask as a 1-bit PNG: what the page receives (5x faster to encode).

    The files in ``masks/`` stay 8-bit 0/255 (the label file contract); a 1-bit PNG decodes
    to the same 0/255 values in the browser and in OpenCV.
    """
    ok, data = cv2.imencode('.png', mask.astype(np.uint8) * 255,
                            [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise AnnotationError(500, 'could not encode the mask')
    return data.tobytes()


class Workspace:
    """Label the photographs of ``folder`` with a :class:`FlowerSegmenter`'s scores.

    Parameters
    ----------
    folder : path
        The photo folder; label files go to ``folder/masks``.
    segmenter : FlowerSegmenter
        Scores the photographs (its ``score`` method); its ``config.rgr`` gives the RGR
        thresholds of Refine.
    display_side : int
        Longest side of the display copy.
    work_pixels : float
        RGR runs on at most this many pixels (see
        :func:`~flower_seg_ros.core.refinement.seeded.work_scale_for`).
    n_sets : int
        Monte Carlo sets of Refine's RGR.
    """

    def __init__(self, folder, segmenter, display_side=DISPLAY_SIDE, work_pixels=WORK_PIXELS,
                 n_sets=REFINE_SETS):
        self.folder = folder
        self.segmenter = segmenter
        self.display_side = display_side
        self.work_pixels = work_pixels
        self.n_sets = n_sets
        self._scores = OrderedDict()  # stem -> (image, fg score), least recently used first
        self._scores_lock = threading.Lock()
        self._stem_locks = {}  # stem -> lock: one scoring and one save at a time per photo
        self._unreadable = {}  # stem -> message, for photos whose pixels failed to decode
        self._prefetch = ThreadPoolExecutor(1, thread_name_prefix='prefetch')

    # -- the folder ------------------------------------------------------------------------

    def photos(self):
        """Return ``{stem: path}`` of the folder now (409 when two photos share a stem)."""
        try:
            return labels.images_by_stem(self.folder)
        except labels.LabelFileError as error:
            raise AnnotationError(409, str(error).removeprefix('root: ')) from None

    def _photo(self, stem):
        path = self.photos().get(stem)
        if path is None:
            raise AnnotationError(404, f'no photograph "{stem}" in {self.folder}')
        return path

    def _lock(self, stem):
        with self._scores_lock:
            return self._stem_locks.setdefault(stem, threading.Lock())

    def statuses(self):
        """Return the :class:`~flower_seg_ros.core.annotations.PhotoStatus` of every photo."""
        result = []
        for stem, path in self.photos().items():
            status = files.photo_status(self.folder, stem, path)
            if stem in self._unreadable:
                status.status, status.message = files.UNREADABLE, self._unreadable[stem]
            result.append(status)
        return result

    def info(self, stem):
        """Return what the page needs to open ``stem`` (sizes, status, version)."""
        path = self._photo(stem)
        status = files.photo_status(self.folder, stem, path)
        if stem in self._unreadable:
            status.status, status.message = files.UNREADABLE, self._unreadable[stem]
        if status.status == files.UNREADABLE:
            raise AnnotationError(422, status.message)
        display_h, display_w = display_shape((status.height, status.width), self.display_side)
        mask_file = labels.mask_path(self.folder, stem)
        traces_file = labels.traces_path(self.folder, stem)
        return {
            'stem': stem, 'file': path.name, 'status': status.status,
            'message': status.message, 'width': status.width, 'height': status.height,
            'display_width': display_w, 'display_height': display_h,
            'has_mask': self._usable(mask_file, status), 'has_traces':
                self._usable(traces_file, status),
            'version': files.label_version(self.folder, stem),
        }

    @staticmethod
    def _usable(path, status):
        # photo_status names every unusable label file in its message.
        return path.is_file() and f'{labels.MASKS_DIR}/{path.name}' not in status.message

    # -- scores ----------------------------------------------------------------------------

    def _load(self, stem):
        path = self._photo(stem)
        try:
            image = labels.load_image(path)
        except ValueError as error:
            message = str(error).removeprefix('path: ').replace(str(path), path.name)
            self._unreadable[stem] = message
            raise AnnotationError(422, message) from None
        self._unreadable.pop(stem, None)
        return image

    def scores(self, stem):
        """Return ``(image, S)`` of ``stem``, scoring it on first use (cached)."""
        with self._scores_lock:
            if stem in self._scores:
                self._scores.move_to_end(stem)
                return self._scores[stem]
        with self._lock(stem):
            with self._scores_lock:
                if stem in self._scores:
                    return self._scores[stem]
            image = self._load(stem)
            fg = self.segmenter.score(image).fg
            return self.cache_scores(stem, image, fg)

    def cache_scores(self, stem, image, fg):
        """Keep ``(image, S)`` as the scores of ``stem`` (for a caller that has them)."""
        entry = (image, np.ascontiguousarray(fg, np.float32))
        with self._scores_lock:
            self._scores[stem] = entry
            self._scores.move_to_end(stem)
            while len(self._scores) > SCORE_CACHE_SIZE:
                self._scores.popitem(last=False)
        return entry

    def prefetch_after(self, stem):
        """Score, in the background, the photograph after ``stem`` that has no mask yet."""
        stems = [s.stem for s in self.statuses() if s.status not in (files.LABELLED,
                                                                     files.UNREADABLE)]
        later = [s for s in stems if s > stem] or stems
        target = next((s for s in later if s != stem), None)
        with self._scores_lock:
            if target is None or target in self._scores:
                return
        self._prefetch.submit(self._quiet_score, target)

    def _quiet_score(self, stem):
        try:
            self.scores(stem)
        except Exception:  # noqa: B902 -- reported when the page opens that photo
            pass

    def close(self):
        """Stop the background scoring."""
        self._prefetch.shutdown(wait=False, cancel_futures=True)

    # -- what the page shows ---------------------------------------------------------------

    def photo_jpeg(self, stem, quality=90):
        """Return the display copy of ``stem`` as JPEG bytes."""
        with self._scores_lock:
            cached = self._scores.get(stem)
        image = cached[0] if cached is not None else self._load(stem)
        height, width = display_shape(image.shape, self.display_side)
        small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
        ok, data = cv2.imencode('.jpg', cv2.cvtColor(small, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise AnnotationError(500, f'could not encode the display copy of {stem}')
        return data.tobytes()

    def saved_mask_png(self, stem):
        """Return the saved mask of ``stem`` as a 0/255 PNG (404 if none, 409 if unusable)."""
        shape = self._shape(stem)
        path = labels.mask_path(self.folder, stem)
        if not path.is_file():
            raise AnnotationError(404, f'{stem} has no saved mask')
        try:
            mask = labels.load_mask(path, shape)
        except labels.LabelFileError as error:
            raise AnnotationError(409, self._label_error(error, path)) from None
        return mask_png(mask)

    def saved_traces_png(self, stem):
        """Return the saved traces at display size as an RGBA PNG in the page's colours."""
        shape = self._shape(stem)
        path = labels.traces_path(self.folder, stem)
        if not path.is_file():
            raise AnnotationError(404, f'{stem} has no saved traces')
        try:
            traces = labels.load_traces(path, shape)
        except labels.LabelFileError as error:
            raise AnnotationError(409, self._label_error(error, path)) from None
        height, width = display_shape(shape, self.display_side)
        small = cv2.resize(traces, (width, height), interpolation=cv2.INTER_NEAREST)
        rgba = np.zeros((height, width, 4), np.uint8)
        for value, (r, g, b) in TRACE_COLOURS.items():
            rgba[small == value] = (b, g, r, 255)  # OpenCV writes BGRA
        return files.encode_png(rgba)

    @staticmethod
    def _label_error(error, path):
        """Return a label file's error for the page: the file named as ``masks/<name>``."""
        text = str(error).removeprefix('path: ')
        return text.replace(str(path), f'{labels.MASKS_DIR}/{path.name}')

    def _shape(self, stem):
        try:
            return labels.image_size(self._photo(stem))
        except labels.LabelFileError as error:
            raise AnnotationError(422, str(error)) from None

    # -- decoding what the page sends ------------------------------------------------------

    def decode_traces(self, stem, data, shape):
        """Decode gzip-compressed display-size trace labels and scale them to ``shape``."""
        height, width = display_shape(shape, self.display_side)
        try:
            raw = gzip.decompress(data)
        except (OSError, EOFError, zlib.error):
            raise AnnotationError(400, 'traces: not gzip data') from None
        if len(raw) != height * width:
            raise AnnotationError(
                400, f'traces: expected {width}x{height} labels for {stem}, got {len(raw)} bytes')
        small = np.frombuffer(raw, np.uint8).reshape(height, width)
        if small.max(initial=0) > labels.TRACE_FLOWER:
            raise AnnotationError(400, 'traces: values must be 0, 1 or 2')
        if (height, width) == tuple(shape):
            return small.copy()
        return cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)

    @staticmethod
    def decode_mask(data, shape):
        """Decode a mask PNG sent by the page; it must have the photograph's size."""
        array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if array is None:
            raise AnnotationError(400, 'mask: not a PNG image')
        if array.shape != tuple(shape):
            raise AnnotationError(400, f'mask: {array.shape[1]}x{array.shape[0]}, expected the '
                                       f'photo size {shape[1]}x{shape[0]}')
        return array > 127

    # -- actions ---------------------------------------------------------------------------

    def refine(self, stem, traces_gz):
        """Run the seeded RGR; return ``(mask PNG bytes, details dict)``."""
        start = time.perf_counter()
        image, fg = self.scores(stem)
        scored = time.perf_counter()
        self.prefetch_after(stem)  # now that this photo's scores are in, not alongside them
        traces = self.decode_traces(stem, traces_gz, image.shape[:2])
        timings = {}
        params = RGRParams(**{**self._rgr_fields(), 'n_sets': self.n_sets,
                              'work_scale': work_scale_for(image.shape, self.work_pixels)})
        decoded = time.perf_counter()
        result = refine_seeded(image, fg, traces, params, timings)
        refined = time.perf_counter()
        png = mask_png(result.mask)
        done = time.perf_counter()
        stages = {'traces': decoded - scored, **timings, 'png': done - refined}
        return png, {'seconds': round(done - scored, 3), 'score_seconds': round(scored - start, 3),
                     'flower_fraction': round(float(result.mask.mean()), 6),
                     'work_scale': round(params.work_scale, 3),
                     'stages': {name: round(value, 4) for name, value in stages.items()}}

    def _rgr_fields(self):
        rgr = self.segmenter.config.rgr
        return {name: getattr(rgr, name) for name in rgr.__dataclass_fields__}

    def toggle(self, stem, mask_data, x, y):
        """Toggle the blob at image pixel ``(x, y)``; return ``(mask PNG, details)``."""
        image, fg = self.scores(stem)
        mask = self.decode_mask(mask_data, image.shape[:2])
        try:
            new_mask, turned_on, changed = toggle_blob(
                mask, (x, y), fg, candidate_score=self.segmenter.config.rgr.tau_b)
        except ValueError as error:
            raise AnnotationError(400, str(error)) from None
        if new_mask is None:
            raise AnnotationError(422, 'No blob here: click inside a flower blob to remove it, '
                                       'or near a faint detection to add it; paint anything '
                                       'else with the flower brush.')
        return (mask_png(new_mask),
                {'turned_on': turned_on, 'changed': changed})

    def save(self, stem, mask_data, traces_gz, version):
        """Write the label files of ``stem`` if ``version`` is still the one on disk.

        ``mask_data`` (PNG bytes) None saves the traces only (a partly labelled photo); a mask
        already on disk is then kept as ``<stem>.png.bak``. Returns ``(new version, names of
        the files set aside)``.
        """
        shape = self._shape(stem)
        mask = None if mask_data is None else self.decode_mask(mask_data, shape)
        traces = self.decode_traces(stem, traces_gz, shape)
        mask_file = labels.mask_path(self.folder, stem)
        traces_file = labels.traces_path(self.folder, stem)
        with self._lock(stem):
            current = files.label_version(self.folder, stem)
            if version != current:
                raise AnnotationError(
                    409, f'{stem} was saved from another tab or window after this page opened '
                         'it; nothing was written. Open the photo again to see that save (the '
                         'unsaved strokes of this tab are then dropped).')
            status = files.photo_status(self.folder, stem, self._photo(stem))
            set_aside = [path for path in (mask_file, traces_file)
                         if path.is_file() and not self._usable(path, status)]
            if mask is None and mask_file.is_file() and mask_file not in set_aside:
                set_aside.append(mask_file)
            outputs = {traces_file: files.encode_png(traces, compression=3),
                       mask_file: (None if mask is None else
                                   files.encode_png(mask.astype(np.uint8) * 255, compression=3))}
            try:
                kept = files.write_files_atomically(outputs, set_aside)
            except OSError as error:
                reason = error.strerror or str(error)
                raise AnnotationError(
                    507, f'Could not save {stem}: {reason} ({labels.MASKS_DIR}/ in '
                         f'{self.folder}). The files already on disk are unchanged; free some '
                         'space and press Save again - your strokes are still in this page.'
                ) from None
            return files.label_version(self.folder, stem), [path.name for path in kept]
