"""Execute eval tasks: serially, in a process pool, or on Ray.

:func:`run_task` is the unit of work (importable by a worker process or a Ray worker): stream
one (policy, stream) pair up to its largest requested prefix and score every prefix. It returns
the job results; the **driver** writes them (so Ray workers need no shared file system).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

from memix.errors import ExecutorError, FrameSizeError, InputError
from memix.evaluation.jobs import Task
from memix.frame_checks import at_frame

__all__ = ["execute", "run_task"]


def run_task(
    task: Task,
    frames: tuple[int, ...] | None = None,
    on_frame: Callable[[], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``task`` over ``max(frames)`` frames and score each prefix in ``frames``
    (``on_frame()``, optional, after each frame: a progress bar).

    Returns one JSON-ready result dict per prefix (keys ``policy``, ``stream``, ``frames``,
    ``metrics``, ``write_counts``, ``timing``, …). Raises ``ValueError`` when the stream is
    shorter than a requested prefix.
    """
    from memix.evaluation.gt_camera import depth_intrinsics, depth_unusable, stream_metadata
    from memix.evaluation.runner import PolicyRun, iter_stream
    from memix.evaluation.scoring import (
        GroundTruth,
        Prediction,
        ScoringSettings,
        detect_preprocessing,
        score_prefix,
    )

    wanted = tuple(sorted(frames if frames is not None else task.frames))
    s = task.settings
    run = PolicyRun(
        s.backbone,
        task.policy,
        config=s.config,
        weights=s.weights,
        device=task.extra.get("device", "cpu"),
        threads=task.extra.get("threads"),
        streamer_options=s.streamer_options,
        backbone_options=s.backbone_options,
        adapter_options=s.adapter_options,
    )
    try:
        run.reset()
        n_max = wanted[-1]
        poses, depth, pts, conf = [], [], [], []
        gt_pose, gt_depth, gt_k = [], [], []
        counts_at: dict[int, list[int]] = {}
        preprocessing = None
        image_hw: tuple[int, ...] = (0, 0)
        t0 = time.perf_counter()
        for fr in iter_stream(task.stream, stride=s.stride, max_frames=n_max):
            try:
                pred = run.step(fr.image)
            except FrameSizeError as exc:
                raise at_frame(exc, fr.index) from None
            if fr.index == 0:
                preprocessing = detect_preprocessing(fr.image, np.asarray(pred.rgb))
                image_hw = fr.image.shape[:2]
            poses.append(np.asarray(pred.camera_pose, dtype=np.float64))
            depth.append(np.asarray(pred.depth, dtype=np.float32))
            conf.append(np.asarray(pred.conf, dtype=np.float32))
            if "recon" in s.tasks:
                pts.append(np.asarray(pred.pts3d_world, dtype=np.float32))
            gt_pose.append(fr.pose)
            gt_depth.append(fr.depth)
            gt_k.append(fr.intrinsics)
            if fr.index + 1 in wanted:
                counts_at[fr.index + 1] = run.write_counts().tolist()
            if on_frame is not None:
                on_frame()
        elapsed = time.perf_counter() - t0
    finally:
        run.close()
    got = len(poses)
    if got < n_max:
        raise InputError(
            f"{task.stream}: {got} frames at stride {s.stride}, but --frames asks for {n_max}"
        )

    prediction = Prediction(
        poses=np.stack(poses),
        depth=np.stack(depth),
        pts_world=np.stack(pts) if pts else None,
        conf=np.stack(conf),
        preprocessing=preprocessing,
    )
    where = f"{task.stream}" + (f" (frame numbers at stride {s.stride})" if s.stride > 1 else "")
    gt_poses, miss_pose = stack_ground_truth(gt_pose, "pose", where)
    gt_depths, miss_depth = stack_ground_truth(gt_depth, "depth", where)
    gt_ks, miss_k = stack_ground_truth(gt_k, "intrinsics", where)
    meta = stream_metadata(task.stream)  # which camera the GT depth belongs to
    unusable = {}
    if gt_depths is not None and (reason := depth_unusable(meta)):
        gt_depths, unusable["depth"] = None, reason
    elif gt_depths is not None:
        gt_ks = depth_intrinsics(meta, gt_ks, image_hw, gt_depths.shape[1:3], len(gt_depths))
    gt = GroundTruth(
        poses=gt_poses,
        depth=gt_depths,
        intrinsics=gt_ks,
        missing={"pose": miss_pose, "depth": miss_depth, "intrinsics": miss_k},
        unusable=unusable,
    )
    settings = ScoringSettings(**s.scoring)
    results = []
    for n in wanted:
        results.append(
            {
                "policy": task.policy_label,
                "policy_spec": task.policy,
                "policy_fingerprint": task.policy_fingerprint,
                "stream_fingerprint": task.stream_fingerprint,
                "stream": task.stream_label,
                "stream_path": os.fspath(task.stream),
                "frames": n,
                "stride": s.stride,
                "metrics": score_prefix(prediction, gt, n, set(s.tasks), settings),
                "write_counts": counts_at[n],
                "preprocessing": preprocessing,
                "timing": {"frames_run": got, "seconds": elapsed, "fps": got / max(elapsed, 1e-9)},
            }
        )
    return results


def stack_ground_truth(
    items: list[np.ndarray | None], what: str, where: str
) -> tuple[np.ndarray | None, tuple[int, ...]]:
    """Stack one kind of per-frame ground truth (``pose`` [4, 4], ``depth`` [H, W],
    ``intrinsics`` [3, 3]) of a stream.

    Returns ``(stacked, missing)``: None if no frame has it; otherwise every frame stacked, the
    frames without it (or, for poses, with a non-finite one) filled with NaN and listed in
    ``missing`` (the scorer skips a prefix that contains one, naming it).

    Raises:
        InputError: frames disagree on the shape, or a finite pose is not a rigid
            camera-to-world matrix (:func:`memix.metrics.alignment.non_rigid_poses`).
    """
    have = [i for i, x in enumerate(items) if x is not None]
    if not have:
        return None, ()
    first = have[0]
    shape = np.shape(items[first])
    for i in have:
        if np.shape(items[i]) != shape:
            raise InputError(
                f"{where}: frame {i}: ground-truth {what} has shape {np.shape(items[i])}, but "
                f"frame {first}'s has {shape}; every frame's {what} must have the same shape"
            )
    missing = [i for i, x in enumerate(items) if x is None]
    if what == "pose":
        from memix.metrics.alignment import RIGID_RULE, non_rigid_poses

        finite = [i for i in have if np.isfinite(np.asarray(items[i], np.float64)).all()]
        missing += sorted(set(have) - set(finite))  # datasets mark lost tracking with NaN / inf
        off = non_rigid_poses(np.stack([items[i] for i in finite])) if finite else ()
        if len(off):
            i = finite[int(off[0])]
            p = np.asarray(items[i], np.float64)
            raise InputError(
                f"{where}: frame {i}: ground-truth pose is not a rigid camera-to-world matrix "
                f"({RIGID_RULE}); got {np.array2string(p, precision=4, separator=', ')}"
            )
    fill = np.full(shape, np.nan, dtype=np.float32 if what == "depth" else np.float64)
    bad = set(missing)
    stacked = np.stack([fill if i in bad else np.asarray(x) for i, x in enumerate(items)])
    return stacked, tuple(sorted(bad))


def _pool_init() -> None:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def execute(
    tasks: Iterable[Task],
    *,
    missing: Callable[[Task], tuple[int, ...]],
    on_result: Callable[[dict[str, Any]], None],
    workers: int = 1,
    ray_address: str | None = None,
    progress: Callable[[str], None] | None = None,
    bars: bool = False,
) -> int:
    """Run every task that still has missing prefixes; call ``on_result`` for each job result.

    Args:
        tasks: all tasks of the eval.
        missing: returns the prefixes of a task not yet on disk (empty: skip the task).
        on_result: stores one job result (called in the driver process, in completion order).
        workers: processes for a local pool (1: run in this process).
        ray_address: run on Ray instead (``"local"`` starts a local instance, otherwise passed
            to ``ray.init(address=...)``).
        progress: receives one line per finished job (used when ``bars`` are not shown).
        bars: show progress bars (:func:`memix.progress.progress_bar`, only on a terminal):
            overall jobs with ETA, and the running job's frames when jobs run in this process.

    Returns:
        The number of tasks run.

    Raises:
        InputError: ``ray_address`` is given but ray is not installed (or cannot be imported).
        ExecutorError: ``ray.init`` failed (a local instance that did not start, after
            :data:`RAY_LOCAL_ATTEMPTS` tries, or an address that does not answer).
    """
    todo = [(t, missing(t)) for t in tasks]
    todo = [(t, m) for t, m in todo if m]
    from memix.progress import progress_bar, shown

    say = progress or (lambda _msg: None)
    drawn = shown(bars)
    overall = progress_bar(len(todo), desc="eval jobs", unit="job", enabled=bars, position=0)
    job_bar = None
    if drawn and workers <= 1 and ray_address is None:
        job_bar = progress_bar(None, desc="job", enabled=bars, position=1, leave=False)
    try:
        for result_list in _dispatch(todo, workers, ray_address, job_bar):
            for r in result_list:
                on_result(r)
                if not drawn:
                    say(f"done {r['policy']} on {r['stream']} @ {r['frames']} frames")
            overall.update(1)
    finally:
        if job_bar is not None:
            job_bar.close()
        overall.close()
    return len(todo)


def _dispatch(
    todo: list[tuple[Task, tuple[int, ...]]],
    workers: int,
    ray_address: str | None,
    job_bar: Any = None,
) -> Iterator[list[dict[str, Any]]]:
    if not todo:
        return
    if ray_address is not None:
        yield from _dispatch_ray(todo, ray_address)
    elif workers <= 1:
        for task, frames in todo:
            if job_bar is None:
                yield run_task(task, frames)
                continue
            job_bar.reset(total=max(frames))
            job_bar.set_description(f"{task.policy_label} on {task.stream_label}")
            yield run_task(task, frames, on_frame=lambda: job_bar.update(1))
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_pool_init
        ) as pool:
            futures = [pool.submit(run_task, task, frames) for task, frames in todo]
            for fut in as_completed(futures):
                yield fut.result()


# Ray waits a fixed 30 s for a freshly started node to register; a loaded machine can miss that
# once, so a local instance gets one more try before the error.
RAY_LOCAL_ATTEMPTS = 2
_RAY_FALLBACK = "or run without --ray: serially (the default) or with --workers N local processes"


def _dispatch_ray(
    todo: list[tuple[Task, tuple[int, ...]]], address: str
) -> Iterator[list[dict[str, Any]]]:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        _start_ray(ray, address, len(todo))
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_task)
        pending = [remote.remote(task, frames) for task, frames in todo]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def _import_ray() -> Any:
    """``import ray``, or an :class:`InputError` naming the package to install."""
    try:
        import ray
    except ImportError as exc:
        if exc.name == "ray":
            raise InputError(
                "--ray needs the 'ray' extra: pip install 'memix[ray]' (or pip install "
                f"'ray>=2.9'); {_RAY_FALLBACK}"
            ) from exc
        raise InputError(  # ray is there, but something it imports is not
            f"--ray: the installed ray package cannot be imported ({_one_line(exc)}); "
            f"reinstall it: pip install --force-reinstall 'memix[ray]'; {_RAY_FALLBACK}"
        ) from exc
    return ray


def _start_ray(ray: Any, address: str, n_tasks: int) -> None:
    """``ray.init`` for ``--ray ADDRESS``; an :class:`ExecutorError` if it fails."""
    if address == "local":
        cpus = _usable_cpus()
        kwargs: dict[str, Any] = {"num_cpus": cpus, "include_dashboard": False}
        attempts = RAY_LOCAL_ATTEMPTS
        what = (
            f"could not start a local Ray instance (--ray local: {cpus} CPU(s), so up to {cpus} "
            f"parallel worker(s) for {n_tasks} task(s))"
        )
        todo = (
            "Retry when the machine is less loaded, run `ray stop` if Ray processes of an "
            f"earlier run are left over, {_RAY_FALLBACK}."
        )
    else:
        kwargs = {"address": address}
        attempts = 1  # a wrong address or a cluster that is down does not heal on a retry
        what = f"could not connect to the Ray cluster at --ray {address} (for {n_tasks} task(s))"
        todo = (
            "Check the address and that the cluster is up (`ray status` on its head node), "
            f"{_RAY_FALLBACK}."
        )
    for attempt in range(1, attempts + 1):
        try:
            ray.init(**kwargs)
            return
        except Exception as exc:  # Ray raises Exception, TimeoutError, ConnectionError, ...
            _quiet_shutdown(ray)  # let a retry start clean; reap what a half start left
            if attempt == attempts:
                tries = f" after {attempts} attempts" if attempts > 1 else ""
                reason = _one_line(exc)
                end = "" if reason.endswith("…") else "."
                raise ExecutorError(f"{what}{tries}: {reason}{end} {todo}") from exc


def _quiet_shutdown(ray: Any) -> None:
    with contextlib.suppress(Exception):  # best effort after a failed ray.init
        ray.shutdown()


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """``exc`` as ``Type: message`` on one line (whitespace collapsed, long text cut)."""
    text = " ".join(str(exc).split()).rstrip(".")
    if len(text) > limit:
        text = text[: limit - 1].rstrip() + "…"
    kind = type(exc).__name__
    return f"{kind}: {text}" if text and kind != "Exception" else (text or kind)


def _ray_task(task: Task, frames: tuple[int, ...]) -> list[dict[str, Any]]:
    _pool_init()
    return run_task(task, frames)
