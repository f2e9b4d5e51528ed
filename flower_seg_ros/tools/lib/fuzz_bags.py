"""``flower-seg fuzz``'s bag target: damaged bags through ``segment`` and ``map``, checked.

Bit-flipped, truncated and metadata-damaged copies (:func:`corrupt_bag`) of a small simulated
row drive (``flower-seg simulate-row``; MCAP, and a sqlite3 ``.db3`` copy: the format the
project's ``--write-bag-storage sqlite3`` writes), also with sound containers around damaged
messages (:func:`rewrite_bag`), a copy without ``/tf`` and ``/tf_static``, and a trees file that
does not parse, go through ``flower-seg segment BAG --topic T -o OUT`` and ``flower-seg map BAG
--trees F -o OUT`` (``--bag-tools``; ``--refinement none``) as subprocesses (:class:`BagFuzz`):
each must end with exit status 0, 1 or 2 (never a signal), never print a Python traceback, say
why on stderr when it is not 0, and leave nothing half-written in ``OUT`` (:func:`check_output`:
no ``*.tmp``; every CSV, JSON and PNG complete; ``map`` with status 0 or 1 has all of its
outputs).
"""

import collections
import csv
import json
import pathlib
import random
import shutil
import subprocess
import sys
import time

from flower_seg_ros.tools.lib.fuzz_harness import _counts_text, _flip

#: The simulated row drive's camera topic.
IMAGE_TOPIC = '/camera/image_raw/compressed'


def _tool(*arguments, timeout=600):
    """Run ``flower-seg ARGUMENTS`` (this interpreter); return (status, stdout, stderr, s)."""
    started = time.monotonic()
    command = [sys.executable, '-m', 'flower_seg_ros.cli'] + [str(a) for a in arguments]
    try:
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, errors='replace', timeout=timeout)
        code, out, err = done.returncode, done.stdout, done.stderr
    except subprocess.TimeoutExpired as expired:
        code, out, err = 'timeout', str(expired.stdout or ''), str(expired.stderr or '')
    return code, out, err, time.monotonic() - started


def rewrite_bag(source, target, storage='mcap', keep=None, damage=None):
    """Write the messages of bag ``source`` to a new bag ``target`` (``mcap`` or ``sqlite3``).

    ``keep(topic)`` false leaves a topic out; ``damage(topic, raw)`` returns the serialized
    message to write instead of ``raw`` (e.g. bit-flipped: a bag whose container is sound and
    whose messages are not). Returns the messages damaged.
    """
    from flower_seg_ros.tools.lib.bag_io import _open_reader, typestore
    from rosbags.rosbag2 import StoragePlugin, Writer
    reader = _open_reader(source)
    store = typestore()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(pathlib.Path(target), version=Writer.VERSION_LATEST, storage_plugin=plugin)
    writer.open()
    damaged = 0
    try:
        connections = {}
        for connection in reader.connections:
            if keep is None or keep(connection.topic):
                connections[connection.id] = writer.add_connection(
                    connection.topic, connection.msgtype, typestore=store)
        for connection, log_time, raw in reader.messages():
            if connection.id not in connections:
                continue
            data = bytes(raw)
            if damage is not None:
                changed = damage(connection.topic, data)
                damaged += int(changed != data)
                data = changed
            writer.write(connections[connection.id], log_time, data)
    finally:
        writer.close()
        reader.close()
    return damaged


def _damage_messages(rng):
    """Return a ``damage`` for :func:`rewrite_bag`: a third of the messages bit-flipped or cut.

    The flips go after the 4-byte CDR header, mostly into the first 64 bytes (the header's
    stamp and frame_id, sequence lengths, the camera info's and transforms' numbers).
    """
    def damage(topic, raw):
        if rng.random() > 0.33 or len(raw) <= 4:
            return raw
        if rng.random() < 0.25:
            return raw[:rng.randrange(len(raw))]
        data = bytearray(raw)
        for _ in range(rng.choice((1, 2, 4))):
            reach = min(len(data), 64) if rng.random() < 0.8 else len(data)
            index = rng.randrange(4, max(5, reach))
            if index < len(data):
                data[index] ^= 1 << rng.randrange(8)
        return bytes(data)
    return damage


def corrupt_bag(source, target, kind, rng):
    """Copy bag folder ``source`` to ``target`` with its data file ``kind``-damaged.

    ``bitflip``: bits flipped, half in the first and last 16 KiB (headers, index, summary),
    half anywhere; ``truncate``: cut at a random point; ``metadata``: ``metadata.yaml`` cut
    short or bit-flipped; ``messages``: the messages' serialized data damaged in a sound
    container (:func:`rewrite_bag`). Returns a line saying what was done.
    """
    if kind == 'messages':
        storage = 'sqlite3' if any(p.suffix == '.db3' for p in pathlib.Path(source).iterdir()) \
            else 'mcap'
        damaged = rewrite_bag(source, target, storage, damage=_damage_messages(rng))
        return f'{damaged} serialized messages bit-flipped or cut, the container sound'
    shutil.copytree(source, target)
    data_file = next(p for p in sorted(pathlib.Path(target).iterdir())
                     if p.suffix in ('.mcap', '.db3'))
    if kind == 'metadata':
        meta = pathlib.Path(target) / 'metadata.yaml'
        text = meta.read_bytes()
        if rng.random() < 0.5:
            meta.write_bytes(text[:rng.randrange(len(text))])
            return f'metadata.yaml cut to {meta.stat().st_size} of {len(text)} bytes'
        meta.write_bytes(_flip(text, rng, 8))
        return 'metadata.yaml: 8 bits flipped'
    data = data_file.read_bytes()
    if kind == 'truncate':
        size = rng.randrange(len(data))
        data_file.write_bytes(data[:size])
        return f'{data_file.name} cut to {size} of {len(data)} bytes'
    data = bytearray(data)
    flips = rng.choice((1, 4, 16, 64, 256))
    edge = min(16384, len(data) // 2)
    for index in range(flips):
        if index % 2 == 0:
            at = rng.randrange(edge) if rng.random() < 0.5 else len(data) - 1 - rng.randrange(edge)
        else:
            at = rng.randrange(len(data))
        data[at] ^= 1 << rng.randrange(8)
    data_file.write_bytes(bytes(data))
    return f'{data_file.name}: {flips} bits flipped'


def check_output(out, tool, code):
    """Return the problems of a tool's output folder ``out`` (empty list: nothing half-written).

    No ``*.tmp`` left; every CSV parses with every row complete; every JSON parses; every PNG
    reads; ``map`` with status 0 or 1 wrote trees.csv, trees.geojson, bloom_map.png and
    map_state.json.
    """
    out = pathlib.Path(out)
    problems = []
    if not out.exists():
        return problems
    for path in out.rglob('*'):
        if path.is_dir():
            continue
        if path.name.endswith('.tmp'):
            problems.append(f'{path.name} left behind')
        elif path.suffix == '.csv':
            with open(path, newline='') as stream:
                rows = list(csv.reader(stream))
            if not rows or any(len(row) != len(rows[0]) for row in rows):
                problems.append(f'{path.name}: incomplete rows')
        elif path.suffix in ('.json', '.geojson'):
            try:
                json.loads(path.read_text())
            except ValueError as error:
                problems.append(f'{path.name}: {error}')
        elif path.suffix == '.png':
            import cv2
            if cv2.imread(str(path)) is None:
                problems.append(f'{path.name}: does not read')
    if tool == 'map' and code in (0, 1):
        for name in ('trees.csv', 'trees.geojson', 'bloom_map.png', 'map_state.json'):
            if not (out / name).is_file():
                problems.append(f'{name} missing')
    return problems


class BagFuzz:
    """The bag target: damaged copies of a simulated row through ``segment`` and ``map``."""

    def __init__(self, args, report, work, deadline):
        self.args, self.report, self.work, self.deadline = args, report, work, deadline
        self.rng = random.Random(args.seed + 2)
        self.tools = [t.strip() for t in args.bag_tools.split(',') if t.strip()]
        self.codes = collections.Counter()
        self.tracebacks = 0
        self.problems = []

    def run(self):
        work = self.work / 'bags'
        work.mkdir()
        print('\nbags: simulating a small row drive (2 trees, 320x240 JPEG) ...', flush=True)
        row = work / 'row'
        code, _, err, seconds = _tool('simulate-row', '-o', row, '--trees', 2, '--width',
                                      320, '--rate', 1, '--no-progress', '--seed',
                                      self.args.seed)
        if not self.report.check('bags: the simulated bag was written', code == 0,
                                 err[-300:] if code else ''):
            return
        sources = {'mcap': row / 'bag'}
        try:
            rewrite_bag(row / 'bag', work / 'row_db3', 'sqlite3')
            sources['db3'] = work / 'row_db3'
        except Exception as error:  # noqa: B902 - say so, the MCAP runs still go
            self.report.check('bags: sqlite3 copy of the bag', False, repr(error))
        trees = row / 'trees.csv'
        started = time.monotonic()
        cases = [('mcap without /tf and /tf_static', None, 'no_tf'),
                 ('trees file that does not parse', None, 'bad_trees')]
        formats = sorted(sources)
        corruptions = ('messages', 'bitflip', 'truncate', 'messages', 'metadata', 'bitflip')
        for index in range(self.args.bag_runs):
            fmt = formats[index % len(formats)]
            corruption = corruptions[(index // len(formats)) % len(corruptions)]
            cases.append((fmt, sources[fmt], corruption))
        runs = 0
        for index, (label, source, kind) in enumerate(cases):
            if time.monotonic() > self.deadline:
                print('  time is up: no more bag runs')
                break
            bag, trees_file = work / f'case{index}', trees
            if kind == 'no_tf':
                rewrite_bag(sources['mcap'], bag,
                            keep=lambda topic: topic not in ('/tf', '/tf_static'))
                what = 'no /tf, /tf_static'
            elif kind == 'bad_trees':
                bag, trees_file = sources['mcap'], work / 'bad_trees.csv'
                trees_file.write_bytes(b'tree_id,row_id,x\n1,1,zero\n\xff\xfe,2\n')
                what = 'trees file: a missing column, text for a number, bad UTF-8'
            else:
                what = corrupt_bag(source, bag, kind, self.rng)
            print(f'  case {index}: {label} ({what})', flush=True)
            tools = [('segment', ('segment', bag, '--topic', IMAGE_TOPIC)),
                     ('map', ('map', bag, '--trees', trees_file))]
            for tool, arguments in tools:
                if tool not in self.tools or (kind == 'bad_trees' and tool == 'segment'):
                    continue
                out = work / f'out{index}_{tool}'
                # No refinement: the damage is in reading and decoding, and the CPU time
                # goes to more runs.
                code, stdout, err, seconds = _tool(*arguments, '-o', out, '--no-progress',
                                                   '--refinement', 'none')
                runs += 1
                self._check_run(tool, code, stdout, err, out, seconds)
        self._print(runs, time.monotonic() - started)

    def _check_run(self, tool, code, stdout, err, out, seconds):
        self.codes[f'{tool} {code}'] += 1
        tracebacks = (stdout + err).count('Traceback (most recent call last)')
        self.tracebacks += tracebacks
        # What the user reads: the tool's own line on stderr (libjpeg and tf2 write there
        # too), else its summary.
        lines = [line.strip() for line in err.splitlines() if 'flower-seg' in line]
        lines += [line.strip() for line in stdout.splitlines() if line.strip()][-1:]
        lines += [line.strip() for line in err.splitlines() if line.strip()][-1:]
        message = lines[0][:200] if lines else ''
        problems = []
        if code not in (0, 1, 2):
            problems.append(f'exit status {code}')
        if tracebacks:
            problems.append(f'{tracebacks} traceback(s): {message}')
        if code != 0 and not err.strip():
            problems.append('no message saying why')
        problems += check_output(out, tool, code)
        print(f'    {tool}: exit {code} in {seconds:.0f} s: {message}', flush=True)
        for problem in problems:
            print(f'      problem: {problem}')
        self.problems += [f'{tool}: {p}' for p in problems]
        if tracebacks:
            (out.parent / f'{out.name}.stderr.txt').write_text(stdout + err)

    def _print(self, runs, seconds):
        report = self.report
        print(f'  {runs} tool runs in {seconds:.0f} s; by exit status: '
              f'{_counts_text(self.codes)}; tracebacks {self.tracebacks}')
        report.check('bags: every run ended with exit status 0, 1 or 2',
                     all(k.split()[1] in ('0', '1', '2') for k in self.codes))
        report.check('bags: tracebacks 0', self.tracebacks == 0, str(self.tracebacks))
        report.check('bags: clear messages, nothing half-written', not self.problems,
                     '; '.join(self.problems[:5]))
