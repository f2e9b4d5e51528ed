"""Bag chunks on Ray: one actor per worker loads the network once and segments chunk after chunk.

``flower-seg segment BAG... --topic T --ray [ADDRESS]`` calls :func:`run_chunks`. Without an
address it starts a new local Ray for the run (``ray.init(address='local')``, so a stale or
foreign cluster on the machine is not joined by accident); with one it joins that cluster
(``ray start --head`` prints it; ``auto`` finds a cluster started on this machine).
The driver reads the weights file and puts its bytes in Ray's object store, so the model is
needed on the driver's machine only; the bags must be readable at the same path on every node
(a shared or copied folder), and the package installed in the Python that Ray runs there.

Each actor (``num_cpus=--cpus-per-worker``) runs :func:`.segment_bags.process_chunk` with
the masks packed as PNG. The driver keeps two chunks queued per actor and takes results as
they finish. A chunk whose task fails (its worker died, or it raised) is sent out again up to
``--retries`` times, each retry reported on stderr; an actor that dies is restarted by Ray up
to ``--retries`` times; a chunk still failing after that is returned as failed, never dropped.
"""

import collections
import os
import tempfile

from flower_seg_ros.tools.lib import segment_bags

#: Chunks kept queued on each actor, so it never waits for the driver between chunks.
QUEUED_PER_WORKER = 2
#: Actors of a run are named ``<ACTOR_PREFIX>-<run id>-<i>`` in the Ray namespace.
ACTOR_PREFIX = 'flower-seg-worker'


class SegmentWorker:
    """A Ray actor body: the network, loaded once, and the pipeline settings of the run."""

    def __init__(self, model_refs, config, device='cpu'):
        import ray

        from flower_seg_ros.core.pipeline import FlowerSegmenter
        # The weights' bytes come from the driver through the object store, wrapped in a list
        # so that Ray passes the reference (the driver keeps it alive for restarts) and the
        # actor fetches it here; torch.load wants a file.
        model_bytes = ray.get(model_refs[0])
        with tempfile.NamedTemporaryFile(suffix='.pt', delete=False) as stream:
            stream.write(model_bytes)
            path = stream.name
        try:
            self.segmenter = FlowerSegmenter.from_model_file(path, device=device, config=config)
        finally:
            os.unlink(path)
        import socket
        self.name = f'{socket.gethostname()}:{os.getpid()}'

    def process(self, chunk, done, write_masks):
        result = segment_bags.process_chunk(self.segmenter, chunk, done,
                                            write_masks=write_masks, pack_masks=True)
        result.worker = self.name
        return result

    def where(self):
        return self.name


def connect(address):
    """Connect to Ray (a new local one for ``address`` '' or None); return True if we did.

    Raises:
        ValueError: no cluster answers at ``address``.
    """
    import ray
    if ray.is_initialized():
        return False
    try:
        ray.init(address=address or 'local', include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    except (ConnectionError, RuntimeError) as error:
        raise ValueError(f'--ray {address}: cannot connect to a Ray cluster ({error})') from None
    return True


def run_chunks(chunks, done, args, config, on_result, log=print):
    """Run ``chunks`` on Ray actors; call ``on_result`` with each :class:`ChunkResult`.

    ``done`` holds the :func:`.segment_bags.frame_key` keys to skip. Failed chunks are
    handed to ``on_result`` as an empty result with ``error`` set, and returned as a list of
    (chunk, reason).
    """
    import ray

    from flower_seg_ros.core.network import default_model_path, load_flower_net

    model_path = args.model or default_model_path()
    load_flower_net(model_path)        # a bad weights file fails here, before any actor
    with open(model_path, 'rb') as stream:
        model_bytes = stream.read()
    started_ray = connect(args.ray)
    try:
        cpus = int(ray.cluster_resources().get('CPU', 1))
        per_worker = float(args.cpus_per_worker)
        workers = args.workers or max(1, int(cpus // per_worker))
        log(f'flower-seg segment: Ray with {cpus} CPU(s): {workers} worker(s), '
            f'{len(chunks)} chunk(s)')
        actors, model_ref = start_workers(ray, args, config, model_bytes, workers)
        try:
            return dispatch(ray, actors, chunks, done, args, on_result, log)
        finally:
            for actor in actors:
                ray.kill(actor)
            del model_ref
    finally:
        if started_ray:
            ray.shutdown()


def start_workers(ray, args, config, model_bytes, workers):
    """Create ``workers`` actors holding the network (``model_bytes``).

    Returns (actor handles, the weights' object reference): keep the reference while the
    actors run, since a restarted actor fetches the weights again. The actors load the network
    in the background; the first chunks wait for that on the actor.
    """
    remote = ray.remote(SegmentWorker)
    model_ref = ray.put(model_bytes)
    run_id = os.urandom(3).hex()
    actors = [remote.options(num_cpus=float(args.cpus_per_worker), max_restarts=args.retries,
                             max_task_retries=0, name=f'{ACTOR_PREFIX}-{run_id}-{i}')
              .remote([model_ref], config, args.device) for i in range(workers)]
    return actors, model_ref


def dispatch(ray, actors, chunks, done, args, on_result, log=print):
    """Send ``chunks`` to ``actors``, retrying failed ones; return the failed (chunk, reason)."""
    workers = len(actors)
    deaths = collections.Counter()
    queue = collections.deque((chunk, 0) for chunk in chunks)
    in_flight = {}                     # object ref -> (actor index, chunk, attempt)
    load = collections.Counter()
    failed = []
    write_masks = bool(args.write_bag)
    done_of = _split_done(chunks, done)

    def fail(chunk, reason):
        failed.append((chunk, reason))
        on_result(segment_bags.ChunkResult(chunk, error=reason))

    while queue or in_flight:
        alive = [i for i in range(workers) if deaths[i] <= args.retries]
        if not alive and not in_flight:
            for chunk, _ in queue:
                fail(chunk, 'no Ray worker left (all died more often than --retries)')
            break
        for i in alive:
            while queue and load[i] < QUEUED_PER_WORKER:
                chunk, attempt = queue.popleft()
                ref = actors[i].process.remote(chunk, done_of[chunk.index], write_masks)
                in_flight[ref] = (i, chunk, attempt)
                load[i] += 1
        ready, _ = ray.wait(list(in_flight), num_returns=1)
        i, chunk, attempt = in_flight.pop(ready[0])
        load[i] -= 1
        try:
            result = ray.get(ready[0])
        except ray.exceptions.RayError as error:
            if isinstance(error, ray.exceptions.RayActorError):
                deaths[i] += 1
            reason = _reason(error)
            if attempt < args.retries:
                log(f'flower-seg segment: chunk {chunk.index} ({chunk.describe()}) failed '
                    f'on worker {i}: {reason}; retrying ({attempt + 1}/{args.retries})')
                queue.appendleft((chunk, attempt + 1))
            else:
                log(f'flower-seg segment: chunk {chunk.index} ({chunk.describe()}) failed '
                    f'{attempt + 1} time(s): {reason}')
                fail(chunk, f'failed {attempt + 1} time(s) on Ray: {reason}')
            continue
        if result.error:
            log(f'flower-seg segment: {result.error}')
            failed.append((chunk, result.error))
        on_result(result)
    return failed


def _split_done(chunks, done):
    """Return chunk index -> the done keys inside that chunk (sent with its task)."""
    by_chunk = collections.defaultdict(set)
    spans = collections.defaultdict(list)
    for chunk in chunks:
        spans[(chunk.bag, chunk.topic)].append(chunk)
    for key in done:
        for chunk in spans.get((key[0], key[1]), ()):
            if chunk.start <= int(key[2]) < chunk.stop:
                by_chunk[chunk.index].add(key)
                break
    return {chunk.index: frozenset(by_chunk[chunk.index]) for chunk in chunks}


def _reason(error):
    """Return one line for a Ray error: its type and the first line of its cause."""
    text = str(error).strip().splitlines()
    first = next((line for line in text if line.strip()), '')
    return f'{type(error).__name__}: {first[:300]}'
