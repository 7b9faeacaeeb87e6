"""The eval executor's Ray start-up: a failing ``ray.init`` or a missing / broken ray install is
one memix error naming what was started, why it failed and what to do (no Ray traceback)."""

from __future__ import annotations

import builtins
import subprocess
import sys
from types import SimpleNamespace

import pytest

from memix.cli import main
from memix.errors import ExecutorError, InputError
from memix.evaluation import worker

# Ray's own wording when a local node misses its start-up wait (ray/_private/node.py).
NODE_TIMEOUT = (
    "The current node timed out during startup. This could happen because some of the raylet "
    "failed to startup or the GCS has become overloaded."
)
NO_CLUSTER = (
    "Could not find any running Ray instance. Please specify the one to connect to by setting "
    "`--address` flag or `RAY_ADDRESS` environment variable."
)


def _execute(address: str, n_tasks: int = 1) -> int:
    """``execute`` on ``n_tasks`` placeholder tasks (never run: ray.init fails first)."""
    return worker.execute(
        [object() for _ in range(n_tasks)],
        missing=lambda _t: (4,),
        on_result=lambda _r: pytest.fail("no job may run"),
        ray_address=address,
    )


@pytest.fixture
def failing_init(monkeypatch):
    """Make ``ray.init`` raise ``exc`` (set ``.exc``); ``.calls`` records its kwargs."""
    ray = pytest.importorskip("ray")
    box = SimpleNamespace(exc=None, calls=[])

    def init(**kwargs):
        box.calls.append(kwargs)
        raise box.exc

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    return box


def test_local_ray_start_timeout_is_an_executor_error(failing_init) -> None:
    failing_init.exc = Exception(NODE_TIMEOUT)
    with pytest.raises(ExecutorError) as info:
        _execute("local", n_tasks=6)
    cpus = worker._usable_cpus()
    assert str(info.value) == (
        f"could not start a local Ray instance (--ray local: {cpus} CPU(s), so up to {cpus} "
        "parallel worker(s) for 6 task(s)) after 2 attempts: The current node timed out during "
        "startup. This could happen because some of the raylet failed to startup or the GCS has "
        "become overloaded. Retry when the machine is less loaded, run `ray stop` if Ray "
        "processes of an earlier run are left over, or run without --ray: serially (the "
        "default) or with --workers N local processes."
    )
    assert len(failing_init.calls) == worker.RAY_LOCAL_ATTEMPTS == 2  # one retry, then give up
    assert failing_init.calls[0] == {"num_cpus": cpus, "include_dashboard": False}


def test_ray_cluster_address_failure_names_the_address(failing_init) -> None:
    failing_init.exc = ConnectionError(NO_CLUSTER)
    with pytest.raises(ExecutorError) as info:
        _execute("auto", n_tasks=3)
    msg = str(info.value)
    assert msg.startswith(
        "could not connect to the Ray cluster at --ray auto (for 3 task(s)): ConnectionError: "
        "Could not find any running Ray instance."
    )
    assert "Check the address and that the cluster is up (`ray status` on its head node)" in msg
    assert "--workers N" in msg and "attempts" not in msg
    assert failing_init.calls == [{"address": "auto"}]  # no retry against a remote address


def test_a_multi_line_ray_reason_becomes_one_line(failing_init) -> None:
    failing_init.exc = TimeoutError(
        "Timed out after 30 seconds while waiting for node to startup.\n"
        "   Did not find socket name /tmp/ray/plasma_store\n\n" + "x" * 1000
    )
    with pytest.raises(ExecutorError) as info:
        _execute("local")
    msg = str(info.value)
    assert "\n" not in msg and len(msg) < 800
    assert (
        ": TimeoutError: Timed out after 30 seconds while waiting for node to startup. Did not "
        "find socket name /tmp/ray/plasma_store xxx"
    ) in msg
    assert "x… Retry when" in msg  # cut, then the advice


def test_local_start_is_retried_once_and_the_second_try_is_used() -> None:
    calls: list[dict] = []
    shutdowns: list[int] = []

    def init(**kwargs):
        calls.append(kwargs)
        if len(calls) == 1:
            raise Exception(NODE_TIMEOUT)

    fake = SimpleNamespace(init=init, shutdown=lambda: shutdowns.append(1))
    worker._start_ray(fake, "local", 2)  # no error: the retry came up
    assert len(calls) == 2 and calls[0] == calls[1]
    assert shutdowns == [1]  # the half-started first try was cleaned up before the retry


def test_keyboard_interrupt_in_ray_init_is_not_swallowed() -> None:
    def init(**_kw):
        raise KeyboardInterrupt

    fake = SimpleNamespace(init=init, shutdown=lambda: None)
    with pytest.raises(KeyboardInterrupt):
        worker._start_ray(fake, "local", 1)


def test_ray_not_installed_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(InputError) as info:
        _execute("local")
    msg = str(info.value)
    assert (
        "--ray needs the 'ray' extra: pip install 'memix[ray]' (or pip install 'ray>=2.9')" in msg
    )
    assert "or run without --ray: serially (the default) or with --workers N" in msg


def test_broken_ray_install_says_what_is_missing(monkeypatch) -> None:
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "ray":
            raise ModuleNotFoundError("No module named 'grpc'", name="grpc")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "ray", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(InputError) as info:
        _execute("local")
    assert str(info.value).startswith(
        "--ray: the installed ray package cannot be imported (ModuleNotFoundError: No module "
        "named 'grpc'); reinstall it: pip install --force-reinstall 'memix[ray]'"
    )


def _eval_argv(stream, out, address: str) -> list[str]:
    return [
        "eval", "pose", "--backbone", "toy", "--policy", "cut3r", "--stream", str(stream),
        "--frames", "4",
        "--out", str(out), "--threads", "1", "--no-plots", "--ray", address,
    ]  # fmt: skip


def test_cli_prints_a_ray_start_failure_as_one_error_line(
    failing_init, streams, tmp_path, capsys
) -> None:
    failing_init.exc = RuntimeError("raylet failed to start:\n  see /tmp/ray/session/raylet.err")
    rc = main(_eval_argv(streams[0], tmp_path / "ev", "local"))
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("memix: error:")]
    assert len(errors) == 1 and err.rstrip("\n").endswith(errors[0])  # one line, and the last
    assert errors[0].startswith("memix: error: could not start a local Ray instance (--ray local:")
    assert (
        "after 2 attempts: RuntimeError: raylet failed to start: see /tmp/ray/session/raylet.err. "
        "Retry when the machine is less loaded"
    ) in errors[0]


def test_cli_process_exits_2_on_a_bad_ray_address(streams, tmp_path) -> None:
    # The real ray.init: an address it cannot parse fails at once, without any cluster.
    pytest.importorskip("ray")
    cmd = [sys.executable, "-m", "memix.cli", *_eval_argv(streams[0], tmp_path / "ev", "bad::x")]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    last = proc.stderr.rstrip("\n").splitlines()[-1]
    assert last.startswith(
        "memix: error: could not connect to the Ray cluster at --ray bad::x (for 1 task(s)): "
        "ValueError: "
    ), proc.stderr
    assert last.endswith("or with --workers N local processes.")
