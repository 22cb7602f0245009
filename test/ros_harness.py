"""A test-side ROS node in a private context, and child node processes, for integration tests.

Every wait is bounded; children are always stopped. The environment (domain id, localhost-only
discovery) comes from the ``ros_env`` fixture and is applied before the private context starts.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

REPO = Path(__file__).resolve().parents[1]


@contextmanager
def private_context(env: dict[str, str]) -> Iterator[rclpy.Context]:
    """A private rclpy context on ``env``'s domain and discovery range (set before init, and
    restored after), for nodes made in the test process."""
    keys = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION')
    saved = {k: os.environ.get(k) for k in keys}
    for k in keys:
        if k in env:
            os.environ[k] = env[k]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def probe_node(env: dict[str, str], name: str = 'test_probe') -> Iterator[tuple[Node, Callable]]:
    """A node in its own context on ``env``'s domain; yields ``(node, spin_until)``."""
    with private_context(env) as ctx:
        node = rclpy.create_node(name, context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        node.executor_for_test = executor  # type: ignore[attr-defined]  # for spin_until below

        def spin(predicate: Callable[[], bool], timeout: float) -> bool:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if predicate():
                    return True
                executor.spin_once(timeout_sec=0.05)
            return predicate()

        try:
            yield node, spin
        finally:
            executor.shutdown()
            node.destroy_node()


def spin_until(
    node: Node, done: Callable[[], bool], timeout: float, what: str, details: Callable[[], str]
) -> None:
    """Spin a :func:`probe_node` until ``done()``; after ``timeout`` real seconds fail the test
    with ``what`` it waited for and ``details()`` (the children's logs)."""
    executor = node.executor_for_test  # type: ignore[attr-defined]
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            pytest.fail(f'timed out after {timeout} s waiting for {what}\n{details()}')
        executor.spin_once(timeout_sec=0.05)


# rmw_fastrtps drops a service response when the client's response reader has not matched the
# server's writer within 100 ms of the request (ros2/rmw_fastrtps#390 and #467): the client then
# waits for ever, though the server answered. Seen once in CI on a loaded machine (a parameter
# get_parameters call, all five nodes running, their services ready).
SERVICE_RETRY_S = 5.0


def call_service(
    node: Node,
    send: Callable[[], Any],
    timeout: float,
    what: str,
    details: Callable[[], str],
) -> Any:
    """The result of an idempotent service call made by ``send()`` (it returns the future) from
    a :func:`probe_node`: sent again every :data:`SERVICE_RETRY_S` seconds without a response
    (a lost response, see above), the test failed after ``timeout`` with ``what`` and
    ``details()``. A server that never answers still fails the test."""
    executor = node.executor_for_test  # type: ignore[attr-defined]
    end = time.monotonic() + timeout
    sent = 0
    while time.monotonic() < end:
        fut = send()
        sent += 1
        again = min(end, time.monotonic() + SERVICE_RETRY_S)
        while not fut.done() and time.monotonic() < again:
            executor.spin_once(timeout_sec=0.05)
        if fut.done():
            return fut.result()
        fut.cancel()
    pytest.fail(f'timed out after {timeout} s ({sent} requests) waiting for {what}\n{details()}')


def spin_for(node: Node, seconds: float) -> None:
    """Spin a :func:`probe_node` for ``seconds`` real seconds."""
    executor = node.executor_for_test  # type: ignore[attr-defined]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


@contextmanager
def node_process(module: str, env: dict[str, str], *ros_args: str) -> Iterator[subprocess.Popen]:
    """``python -m module --ros-args ...`` as a child; SIGINT, then kill, on exit."""
    proc = subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args', *ros_args],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def describe(proc: subprocess.Popen) -> str:
    """The child's state and, if it has exited, its output (for assertion messages)."""
    if proc.poll() is None:
        return f'{proc.args[2]} still running'
    out = proc.stdout.read() if proc.stdout else ''
    return f'{proc.args[2]} exited with {proc.returncode}:\n{out}'
