"""Helpers for testing the nodes: a tiny model folder whose roadmap is known by hand, and a node
under test spun in-process beside a peer node. Used by test/defnet_ros (the test tree is no package
to import from)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import rclpy
import torch
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Header

from defnet_core.bench_policy import random_models
from defnet_core.lsr import LSRConfig, Roadmap
from defnet_core.policy import DeFNetPolicy
from defnet_core.workspace import WorkspaceConfig

TINY = {"vae": {"image_size": 32, "latent_dim": 4, "widths": (4, 8, 8, 8), "fc_dim": 16},
        "flownet": {"widths": (2, 4, 4, 4, 4)}, "picknet": {"channels": 4}}


def build_tiny_model(folder: Path, heights: list[np.ndarray], seed: int = 0) -> Path:
    """A model folder of random tiny modules whose roadmap is the chain heights[0] - heights[1] - ...,
    one node at each height map's own latent."""
    torch.set_num_threads(1)
    models = random_models(TINY, seed=seed)
    with torch.inference_mode():
        latents = models["vae"].eval().encode(torch.from_numpy(np.stack(heights).astype(np.float32)))[0]
    latents = latents.double().numpy()
    n = len(latents)
    roadmap = Roadmap(latents, np.ones(n, dtype=np.int64), np.array([[i, i + 1] for i in range(n - 1)]),
                      np.ones(n - 1, dtype=np.int64), {}, 0.0, LSRConfig())
    DeFNetPolicy(models["vae"], models["flownet"], models["picknet"], roadmap, workspace=WorkspaceConfig.load()
                 ).save(folder)
    return folder


class Peer:
    """The node under test and a peer node on one executor, in a context of their own."""

    def __init__(self, make_node):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = make_node(self.context)
        self.peer = rclpy.create_node("peer", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.received: dict[str, list] = {}

    def listen(self, topic: str, msg_type, qos) -> list:
        self.received[topic] = []
        self.peer.create_subscription(msg_type, topic, self.received[topic].append, qos)
        return self.received[topic]

    def spin_until(self, condition, timeout_s: float = 10.0, what: str = "") -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()
        rclpy.try_shutdown(context=self.context)


def header(sec: int) -> Header:
    h = Header(frame_id="defnet_table")
    h.stamp.sec = sec
    return h
