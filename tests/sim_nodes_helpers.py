"""Test helpers for the sim nodes: tiny TorchScript policies and an in-process rclpy client."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import torch


class LinearPolicy(torch.nn.Module):
    """residual = tanh(W obs + b) * scale: deterministic, depends on every observation entry."""

    def __init__(self, obs_dim: int, scale: float = 0.5, seed: int = 0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.weight = torch.nn.Parameter(torch.randn(47, obs_dim, generator=gen) / obs_dim**0.5)
        self.bias = torch.nn.Parameter(torch.randn(47, generator=gen) * 0.1)
        self.scale = scale

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.weight @ obs + self.bias) * self.scale


class NanPolicy(torch.nn.Module):
    """Returns NaN everywhere (a diverged policy)."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.full((47,), float("nan")) + 0.0 * obs.sum()


class ShortPolicy(torch.nn.Module):
    """Returns 46 values instead of 47 (a policy exported for the wrong action space)."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.zeros(46) + 0.0 * obs.sum()


def write_policy(path: Path, obs_dim: int, kind: str = "linear", **meta) -> Path:
    """Script and save a tiny policy with interface-#4 metadata (``metadata.json`` extra file)."""
    module = {"linear": lambda: LinearPolicy(obs_dim), "nan": NanPolicy, "short": ShortPolicy}[kind]()
    scripted = torch.jit.script(module)
    metadata = {"obs_dim": obs_dim, "action_dim": 47, "song": "test", "method": kind, **meta}
    torch.jit.save(scripted, str(path), _extra_files={"metadata.json": json.dumps(metadata)})
    return path


def wait_for(predicate: Callable[[], bool], timeout: float, spin: Callable[[], None] | None = None) -> bool:
    """Poll ``predicate`` (spinning ``spin`` in between) until true or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if spin is not None:
            spin()
        else:
            time.sleep(0.02)
    return predicate()


class RosClient:
    """An rclpy node in the test process (its own context) plus an executor to spin it.

    It sits in the nodes' default namespace, so the nodes' relative topic names resolve the same.
    """

    def __init__(self, name: str = "sim_test_client", namespace: str = "/apr") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin(self, timeout: float = 0.05) -> None:
        """Process pending callbacks (waits at most ``timeout`` s)."""
        self.executor.spin_once(timeout_sec=timeout)

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` or ``timeout`` s."""
        return wait_for(predicate, timeout, self.spin)

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)
