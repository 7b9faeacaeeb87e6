"""Execute eval tasks: serially, in a process pool, or on Ray.

:func:`run_task` is the unit of work (importable by a worker process or a Ray worker): stream
one (policy, stream) pair up to its largest requested prefix and score every prefix. It returns
the job results; the **driver** writes them (so Ray workers need no shared file system).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

from memix.errors import InputError
from memix.evaluation.jobs import Task

__all__ = ["execute", "run_task"]


def run_task(task: Task, frames: tuple[int, ...] | None = None) -> list[dict[str, Any]]:
    """Run ``task`` over ``max(frames)`` frames and score each prefix in ``frames``.

    Returns one JSON-ready result dict per prefix (keys ``policy``, ``stream``, ``frames``,
    ``metrics``, ``write_counts``, ``timing``, …). Raises ``ValueError`` when the stream is
    shorter than a requested prefix.
    """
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
    )
    try:
        run.reset()
        n_max = wanted[-1]
        poses, depth, pts, conf = [], [], [], []
        gt_pose, gt_depth, gt_k = [], [], []
        counts_at: dict[int, list[int]] = {}
        preprocessing = None
        t0 = time.perf_counter()
        for fr in iter_stream(task.stream, stride=s.stride, max_frames=n_max):
            pred = run.step(fr.image)
            if fr.index == 0:
                preprocessing = detect_preprocessing(fr.image, np.asarray(pred.rgb))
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
    gt = GroundTruth(
        poses=gt_poses,
        depth=gt_depths,
        intrinsics=gt_ks,
        missing={"pose": miss_pose, "depth": miss_depth, "intrinsics": miss_k},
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
) -> int:
    """Run every task that still has missing prefixes; call ``on_result`` for each job result.

    Args:
        tasks: all tasks of the eval.
        missing: returns the prefixes of a task not yet on disk (empty: skip the task).
        on_result: stores one job result (called in the driver process, in completion order).
        workers: processes for a local pool (1: run in this process).
        ray_address: run on Ray instead (``"local"`` starts a local instance, otherwise passed
            to ``ray.init(address=...)``).

    Returns:
        The number of tasks run.
    """
    todo = [(t, missing(t)) for t in tasks]
    todo = [(t, m) for t, m in todo if m]
    say = progress or (lambda _msg: None)
    for result_list in _dispatch(todo, workers, ray_address):
        for r in result_list:
            on_result(r)
            say(f"done {r['policy']} on {r['stream']} @ {r['frames']} frames")
    return len(todo)


def _dispatch(
    todo: list[tuple[Task, tuple[int, ...]]], workers: int, ray_address: str | None
) -> Iterator[list[dict[str, Any]]]:
    if not todo:
        return
    if ray_address is not None:
        yield from _dispatch_ray(todo, ray_address)
    elif workers <= 1:
        for task, frames in todo:
            yield run_task(task, frames)
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_pool_init
        ) as pool:
            futures = [pool.submit(run_task, task, frames) for task, frames in todo]
            for fut in as_completed(futures):
                yield fut.result()


def _dispatch_ray(
    todo: list[tuple[Task, tuple[int, ...]]], address: str
) -> Iterator[list[dict[str, Any]]]:
    try:
        import ray
    except ImportError as exc:
        raise InputError("--ray needs the 'ray' extra: pip install 'memix[ray]'") from exc
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, os.cpu_count() or 1), include_dashboard=False)
        else:
            ray.init(address=address)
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


def _ray_task(task: Task, frames: tuple[int, ...]) -> list[dict[str, Any]]:
    _pool_init()
    return run_task(task, frames)
