"""The Ray backend on Ray's own multi-node test cluster (two nodes of one CPU on this machine): a small evaluation
and a two-cell Figure 4 give the local backend's outcomes, with work, checkpoints and stores spread over both nodes."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from ray_helpers import RAY_INIT, fig4_config, local_fig4, outcomes

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

from vrimit_tui.evaluation.backends import LocalBackend  # noqa: E402
from vrimit_tui.evaluation.ray_backend import RayBackend  # noqa: E402
from vrimit_tui.tasks.seeds import eval_seeds  # noqa: E402

NODE = {"num_cpus": 1, "object_store_memory": RAY_INIT["object_store_memory"]}


@pytest.fixture(scope="module")
def cluster_backend():
    cluster = cluster_utils.Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False})
    try:
        cluster.add_node(**NODE)
        cluster.wait_for_nodes()
        cluster.connect()
        yield RayBackend()
    finally:
        ray.shutdown()
        cluster.shutdown()


def test_the_cluster_has_two_nodes_and_both_run_tasks(cluster_backend: RayBackend) -> None:
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2 and cluster_backend.workers == 2

    @ray.remote(num_cpus=1, scheduling_strategy="SPREAD")
    def node_of(_: int) -> str:
        time.sleep(0.5)  # busy long enough that one node's single CPU cannot take all four in turn at once
        return ray.get_runtime_context().get_node_id()

    assert len(set(ray.get([node_of.remote(i) for i in range(4)]))) == 2


def test_evaluation_on_two_nodes_equals_local(cluster_backend: RayBackend) -> None:
    seeds = eval_seeds(3, 4)
    local, steps = LocalBackend(1).run_episodes("reach", "random", seeds)
    remote, remote_steps = cluster_backend.run_episodes("reach", "random", seeds)
    assert [o.to_json() for o in remote] == [o.to_json() for o in local] and remote_steps == steps


def test_two_cell_fig4_on_two_nodes_equals_local(cluster_backend: RayBackend, tmp_path: Path) -> None:
    from vrimit_tui.learning.fig4 import run_fig4

    store, reference = local_fig4()
    result = run_fig4(fig4_config(store, tmp_path / "fig4", equal_steps=False), backend=cluster_backend)
    assert result["cells_done"] == result["cells_planned"] == 2
    expected = [{k: v for k, v in row.items() if k != "bc_equal_steps"} for row in outcomes(reference)]
    assert outcomes(result) == expected
