from __future__ import annotations

import numpy as np
import pytest
import torch

from gspr.gdg.knn import knn, knn_torch, knn_tree
from gspr.gdg.layers import Graph, GraphConv, max_pool, neighbour_max, neighbour_max_reference


def brute_force_knn(points: np.ndarray, k: int) -> np.ndarray:
    d = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1, kind="stable")[:, :k]


def test_knn_matches_brute_force():
    rng = np.random.default_rng(0)
    clouds = rng.normal(size=(3, 300, 3))
    got_tree = knn(torch.from_numpy(clouds).float(), 10).numpy()
    got_torch = knn_torch(torch.from_numpy(clouds), 10).numpy()
    for c, cloud in enumerate(clouds):
        ref = brute_force_knn(cloud, 10)
        np.testing.assert_array_equal(got_tree[c], ref)
        np.testing.assert_array_equal(got_torch[c], ref)
    assert got_tree.dtype == np.int64 and got_tree.shape == (3, 300, 10)


def test_knn_rejects_small_cloud():
    with pytest.raises(ValueError, match="neighbours"):
        knn_tree(np.zeros((5, 3)), 5)
    with pytest.raises(ValueError, match="vertices"):
        knn(torch.zeros(10, 3), 2)


def random_graph(b=2, n=200, j=8, seed=0) -> tuple[torch.Tensor, Graph]:
    g = torch.Generator().manual_seed(seed)
    vertices = torch.randn(b, n, 3, generator=g)
    return vertices, Graph.build(vertices, j)


def test_graph_directions_are_unit_and_point_to_neighbours():
    v, graph = random_graph()
    assert graph.index.shape == (2, 200, 8) and graph.directions.shape == (2, 200, 8, 3)
    torch.testing.assert_close(graph.directions.norm(dim=-1), torch.ones(2, 200, 8))
    delta = v[0, graph.index[0, 5, 3]] - v[0, 5]
    torch.testing.assert_close(graph.directions[0, 5, 3], delta / delta.norm())


def test_fused_kernel_equals_reference_values_and_gradients():
    _, graph = random_graph()
    g = torch.Generator().manual_seed(1)
    support = torch.randn(2, 200, 24, generator=g, requires_grad=True)
    raw_dirs = torch.randn(3, 24, generator=g, requires_grad=True)
    upstream = torch.randn(2, 200, 24, generator=g)
    grads = []
    for fn in (neighbour_max_reference, lambda *a: neighbour_max(*a, chunk_elements=37 * 8 * 24)):
        dirs = torch.nn.functional.normalize(raw_dirs, dim=0)
        out = fn(support, dirs, graph.directions, graph.index)
        out.backward(upstream)
        grads.append((out.detach(), support.grad.clone(), raw_dirs.grad.clone()))
        support.grad, raw_dirs.grad = None, None
    for ref, fused in zip(*grads):
        torch.testing.assert_close(fused, ref, rtol=1e-5, atol=1e-6)
    assert grads[0][2].abs().sum() > 0  # the directions do receive a gradient


def test_conv_and_pool_shapes():
    v, graph = random_graph(n=256)
    conv = GraphConv(5, 12, support=2)
    out = conv(torch.randn(2, 256, 5), graph)
    assert out.shape == (2, 256, 12)
    keep = torch.stack([torch.randperm(256)[:64] for _ in range(2)])
    pooled = max_pool(out, graph.index, keep, 4)
    assert pooled.shape == (2, 64, 12)
    # pooled value = max over the 4 nearest others of the kept point
    b, m = 1, 7
    p = keep[b, m]
    torch.testing.assert_close(pooled[b, m], out[b, graph.index[b, p, :4]].max(dim=0).values)
    with pytest.raises(ValueError, match="channels"):
        conv(torch.randn(2, 256, 4), graph)


def rotation_z_then_x(a: float, b: float) -> torch.Tensor:
    rz = torch.tensor([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]], dtype=torch.float32)
    rx = torch.tensor([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]], dtype=torch.float32)
    return rx @ rz


def test_conv_rotation_equivariant_in_its_directions_not_invariant():
    """u only meets the kernel directions D through u . D, so conv(R V; D) == conv(V; R^T D); with the same D
    a rotated cloud gives different features (the layer is not rotation-invariant)."""
    torch.manual_seed(0)
    v, graph = random_graph(b=1, n=300)
    x = torch.randn(1, 300, 6)
    r = rotation_z_then_x(0.7, 0.3)
    conv = GraphConv(6, 16)
    rotated_graph = Graph.build(v @ r.T, 8)
    assert torch.equal(rotated_graph.index, graph.index)  # the kNN graph is rotation-invariant
    turned = GraphConv(6, 16)
    turned.load_state_dict(conv.state_dict())
    with torch.no_grad():
        turned.directions.copy_(r.T @ conv.directions)
        torch.testing.assert_close(conv(x, rotated_graph), turned(x, graph), rtol=1e-4, atol=1e-5)
        assert (conv(x, rotated_graph) - conv(x, graph)).abs().max() > 1e-2


def test_conv_translation_and_scale_invariant():
    v, graph = random_graph(b=1, n=300)
    x = torch.randn(1, 300, 6)
    conv = GraphConv(6, 16)
    moved = Graph.build(v * 3.5 + torch.tensor([10.0, -4.0, 2.0]), 8)
    with torch.no_grad():
        torch.testing.assert_close(conv(x, moved), conv(x, graph), rtol=1e-4, atol=1e-5)
