"""Units of work on Ray: one actor per worker loads the network once and runs unit after unit.

``flower-seg segment ... --ray [ADDRESS]`` calls :func:`run_units` with its units of work: the
chunks of a bag run (:func:`.bag_chunks.process_chunk`) or the files of an image run
(:func:`.segment_images.segment_file`). Without an address it starts a new local Ray for the
run (``ray.init(address='local')``, so a stale or foreign cluster on the machine is not joined
by accident); with one it joins that cluster (``ray start --head`` prints it; ``auto`` finds a
cluster started on this machine). The driver reads the weights file and puts its bytes in Ray's
object store, so the model is needed on the driver's machine only; the inputs must be readable
at the same path on every node (a shared or copied folder), and the package installed in the
Python that Ray runs there.

Each actor (``num_cpus=--cpus-per-worker``) runs the task function on a unit with its
segmenter. The driver keeps two units queued per actor and takes results as they finish. A
unit whose task fails (its worker died, or it raised) is sent out again up to ``--retries``
times, each retry reported on stderr; an actor that dies is restarted by Ray up to
``--retries`` times; a unit still failing after that is returned as failed, never dropped.

This module knows nothing of bags or images: a unit has an ``index`` and a ``describe()``,
a task ``task(segmenter, unit, *task_args)`` returns a result with a ``worker`` attribute
(and an ``error`` one, set when the unit failed part-way).
"""

import collections
import os
import tempfile

#: Units kept queued on each actor, so it never waits for the driver between units.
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

    def process(self, task, unit, *task_args):
        """Return ``task(segmenter, unit, *task_args)``, its ``worker`` set to this actor."""
        result = task(self.segmenter, unit, *task_args)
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


def run_units(units, task, args, config, on_result, failed_result, task_args=lambda unit: (),
              log=print, noun='chunk'):
    """Run ``task`` on every unit on Ray actors; call ``on_result`` with each result.

    ``args`` carries the run's options (``model``, ``ray``, ``workers``, ``cpus_per_worker``,
    ``retries``, ``device``); ``task_args(unit)`` the task's further arguments for a unit. A
    unit that fails every retry is handed to ``on_result`` as ``failed_result(unit, reason)``.
    Returns the failed units as a list of (unit, reason).

    Raises:
        ValueError: a bad weights file, or no cluster answers at ``args.ray``.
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
            f'{len(units)} {noun}(s)')
        actors, model_ref = start_workers(ray, args, config, model_bytes, workers)
        try:
            return dispatch(ray, actors, units, task, on_result, failed_result, task_args,
                            args.retries, log, noun)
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
    in the background; the first units wait for that on the actor.
    """
    remote = ray.remote(SegmentWorker)
    model_ref = ray.put(model_bytes)
    run_id = os.urandom(3).hex()
    actors = [remote.options(num_cpus=float(args.cpus_per_worker), max_restarts=args.retries,
                             max_task_retries=0, name=f'{ACTOR_PREFIX}-{run_id}-{i}')
              .remote([model_ref], config, args.device) for i in range(workers)]
    return actors, model_ref


def dispatch(ray, actors, units, task, on_result, failed_result, task_args=lambda unit: (),
             retries=2, log=print, noun='chunk'):
    """Send ``units`` to ``actors``, retrying failed ones; return the failed (unit, reason)."""
    workers = len(actors)
    deaths = collections.Counter()
    queue = collections.deque((unit, 0) for unit in units)
    in_flight = {}                     # object ref -> (actor index, unit, attempt)
    load = collections.Counter()
    failed = []

    def fail(unit, reason):
        failed.append((unit, reason))
        on_result(failed_result(unit, reason))

    while queue or in_flight:
        alive = [i for i in range(workers) if deaths[i] <= retries]
        if not alive and not in_flight:
            for unit, _ in queue:
                fail(unit, 'no Ray worker left (all died more often than --retries)')
            break
        for i in alive:
            while queue and load[i] < QUEUED_PER_WORKER:
                unit, attempt = queue.popleft()
                ref = actors[i].process.remote(task, unit, *task_args(unit))
                in_flight[ref] = (i, unit, attempt)
                load[i] += 1
        ready, _ = ray.wait(list(in_flight), num_returns=1)
        i, unit, attempt = in_flight.pop(ready[0])
        load[i] -= 1
        try:
            result = ray.get(ready[0])
        except ray.exceptions.RayError as error:
            if isinstance(error, ray.exceptions.RayActorError):
                deaths[i] += 1
            reason = _reason(error)
            if attempt < retries:
                log(f'flower-seg segment: {noun} {unit.index} ({unit.describe()}) failed '
                    f'on worker {i}: {reason}; retrying ({attempt + 1}/{retries})')
                queue.appendleft((unit, attempt + 1))
            else:
                log(f'flower-seg segment: {noun} {unit.index} ({unit.describe()}) failed '
                    f'{attempt + 1} time(s): {reason}')
                fail(unit, f'failed {attempt + 1} time(s) on Ray: {reason}')
            continue
        if getattr(result, 'error', ''):
            log(f'flower-seg segment: {result.error}')
            failed.append((unit, result.error))
        on_result(result)
    return failed


def _reason(error):
    """Return one line for a Ray error: its type and the first line of its cause."""
    text = str(error).strip().splitlines()
    first = next((line for line in text if line.strip()), '')
    return f'{type(error).__name__}: {first[:300]}'
