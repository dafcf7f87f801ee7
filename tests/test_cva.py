"""The cross-view attention: its projection against ver_sim's, the views a query hits, the grouped and recomputed
sampling against one pass and against the plain per-view layer, its own backward pass by gradcheck."""
import numpy as np
import pytest
import torch

from tests.test_perception import _rig
from ver_model.cva import CrossViewAttention, project, volume_frame_extrinsics
from ver_sim import geometry


def test_reference_point_projects_where_ver_sim_says():
    pos = np.array([2.0, -1.0, 1.45])
    K, E, hw = _rig(pos)
    pts_vol = torch.tensor([[[0.5, 2.0, 0.1]], [[-1.0, -3.0, -0.5]]])
    uv, mask = project(pts_vol, K, volume_frame_extrinsics(E, torch.tensor(pos, dtype=torch.float32)[None]), hw)
    for v in range(4):
        want, depth = geometry.project_points(pts_vol[:, 0].numpy() + pos, K[0, v].numpy().astype(np.float64),
                                              E[0, v].numpy().astype(np.float64))
        got = uv[0, v, :, 0].numpy() * np.array([hw[1], hw[0]])
        inside = (depth > 0) & (want[:, 0] > 0) & (want[:, 0] < hw[1]) & (want[:, 1] > 0) & (want[:, 1] < hw[0])
        assert np.array_equal(mask[0, v, :, 0].numpy(), inside)
        assert np.allclose(got[inside], want[inside], atol=1e-3)
    # the point 2 m ahead at heading 0 (+y) is in view 0 only
    assert mask[0, :, 0, 0].tolist() == [True, False, False, False]


def test_a_query_outside_every_view_attends_to_nothing():
    torch.manual_seed(0)
    attn = CrossViewAttention(16, heads=2, points=3, anchors=1, dropout=0.0)
    q = torch.randn(1, 5, 16)
    feats = torch.randn(1, 4, 16, 6, 8)
    uv = torch.rand(1, 4, 5, 1, 2) * 0.8 + 0.1
    mask = torch.ones(1, 4, 5, 1, dtype=torch.bool)
    mask[:, :, 2] = False                          # query 2 hits no view
    out = attn(q, None, feats, uv, mask)
    assert torch.equal(out[0, 2], q[0, 2])
    assert not torch.allclose(out[0, 1], q[0, 1])
    # and a view that a query does not hit does not change its result
    feats2 = feats.clone()
    mask2 = mask.clone()
    mask2[:, 3, 0] = False
    a = attn(q, None, feats, uv, mask2)
    feats2[:, 3] = 100.0
    b = attn(q, None, feats2, uv, mask2)
    assert torch.allclose(a[0, 0], b[0, 0])


def test_blocked_recomputed_attention_equals_one_pass():
    """Training samples the (batch, view) rows in small groups sampled again in the backward pass, accumulated in
    place; the output and every gradient equal one pass over all rows at once, whatever the grouping (7 pairs: a
    row alone; 60: two or three rows; 10,000: one group)."""
    torch.manual_seed(1)
    attn = CrossViewAttention(16, heads=2, points=3, anchors=2, dropout=0.0, chunk=10_000, train_chunk=7)
    q = torch.randn(2, 50, 16, requires_grad=True)
    feats = torch.randn(2, 4, 16, 6, 8, requires_grad=True)
    uv = torch.rand(2, 4, 50, 2, 2)
    mask = torch.rand(2, 4, 50, 2) > 0.4
    grads = []
    for train_chunk in (7, 60, 10_000):
        attn.train_chunk = train_chunk
        out = attn(q, None, feats, uv, mask)
        g = torch.autograd.grad((out * torch.linspace(-1, 1, 16)).sum(), [q, feats, *attn.parameters()])
        grads.append((out.detach(), g))
    b, gb = grads[-1]
    for a, ga in grads[:-1]:
        assert torch.allclose(a, b, atol=1e-6)
        assert all(torch.allclose(x, y, atol=1e-5) for x, y in zip(ga, gb))


def _plain_cva(attn, q, feats, uv, mask):
    """The layer written the plain way, view by view over all queries, differentiated by autograd: the
    reference for DeformableSum's own backward pass."""
    b, n, c = q.shape
    v, fh, fw = feats.shape[1], feats.shape[3], feats.shape[4]
    hd, d, ap = attn.heads, c // attn.heads, attn.anchors * attn.points
    value = attn.value_proj(feats.permute(0, 1, 3, 4, 2))                         # (B, V, h, w, C)
    off = attn.sampling_offsets(q).view(b, n, hd, attn.anchors, attn.points, 2) / torch.tensor([fw, fh], dtype=q.dtype)
    att = attn.attention_weights(q).view(b, n, hd, ap).softmax(-1)
    hit = mask.any(-1)
    rows = []
    for i in range(b):
        terms = []
        for j in range(v):
            val = value[i, j].permute(2, 0, 1).reshape(hd, d, fh, fw)
            loc = uv[i, j][:, None, :, None, :] + off[i]                             # (N, heads, A, P, 2)
            grid = (2 * loc - 1).permute(1, 0, 2, 3, 4).reshape(hd, n, ap, 2)
            smp = torch.nn.functional.grid_sample(val, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            o = (smp * att[i].permute(1, 0, 2)[:, None]).sum(-1)                   # (heads, d, N)
            terms.append(o.permute(2, 0, 1).reshape(n, c) * hit[i, j][:, None])
        rows.append(sum(terms))
    count = hit.sum(1)
    slots = torch.stack(rows) / count.clamp(min=1)[..., None]
    return q + attn.output_proj(slots) * (count > 0)[..., None]


@pytest.mark.parametrize("offsets", ["query", "group"])
def test_cva_backward_equals_autograd_of_the_plain_layer(offsets):
    """DeformableSum computes its own gradients (samples recomputed per block, nothing kept): they equal autograd's
    through the plain per-view layer, for the queries, the features, the reference points and every parameter,
    with the offsets and weights computed once per query or again in every group."""
    torch.manual_seed(2)
    attn = CrossViewAttention(16, heads=2, points=3, anchors=2, dropout=0.0, train_chunk=5, offsets=offsets)
    with torch.no_grad():                        # non-trivial offsets and weights (the initialisation zeroes them)
        attn.sampling_offsets.weight.normal_(0, 0.3)
        attn.attention_weights.weight.normal_(0, 0.3)
    q = torch.randn(2, 30, 16, requires_grad=True)
    feats = torch.randn(2, 3, 16, 6, 8, requires_grad=True)
    uv = (torch.rand(2, 3, 30, 2, 2) * 1.2 - 0.1).requires_grad_()
    mask = torch.rand(2, 3, 30, 2) > 0.5
    mask[:, :, 0] = False                        # a query that hits no view
    wrt = [q, feats, uv, *attn.parameters()]
    probe = torch.randn(2, 30, 16)
    got = attn(q, None, feats, uv, mask)
    g_got = torch.autograd.grad((got * probe).sum(), wrt)
    want = _plain_cva(attn, q, feats, uv, mask)
    g_want = torch.autograd.grad((want * probe).sum(), wrt)
    assert torch.allclose(got, want, atol=1e-5)
    names = ["query", "feats", "uv"] + [k for k, _ in attn.named_parameters()]
    for name, x, y in zip(names, g_got, g_want):
        assert torch.allclose(x, y, atol=1e-4, rtol=1e-4), name
    assert g_got[2].abs().sum() > 0 and g_got[1].abs().sum() > 0


def test_rows_are_grouped_within_the_budget():
    from ver_model.cva import _groups
    groups = _groups([3, 0, 2, 5, 1, 1, 1, 9, 0, 0, 4], 8)
    assert groups == [(0, 1, 3), (2, 3, 2), (3, 4, 5), (4, 7, 1), (7, 8, 9), (10, 11, 4)]
    # every non-empty row in exactly one group; a group fits the budget unless it is one row longer than it
    assert all((stop - first) * longest <= 8 or stop - first == 1 for first, stop, longest in groups)
    assert _groups([0, 0], 8) == [] and _groups([20, 1], 8) == [(0, 1, 20), (1, 2, 1)]


@pytest.mark.parametrize("offsets", ["query", "group"])
def test_deformable_sum_passes_gradcheck(offsets):
    """Its own backward pass against finite differences in float64: for the values, the reference points and
    either the per-query offsets and weights or the queries and the four linear maps that make them."""
    from ver_model.cva import DeformableSum
    torch.manual_seed(3)
    b, v, n, hd, d, A, P, c = 1, 2, 6, 2, 3, 1, 2, 4
    value = torch.randn(b * v * hd, d, 4, 5, dtype=torch.double, requires_grad=True)
    uv = (torch.rand(b, v, n, A, 2, dtype=torch.double) * 0.8 + 0.1).requires_grad_()
    hit = torch.rand(b, v, n) > 0.3
    order = torch.argsort((~hit).to(torch.int8), dim=-1, stable=True).to(torch.int32)
    if offsets == "query":
        off = (torch.randn(b, n, hd, A, P, 2, dtype=torch.double) * 0.05).requires_grad_()
        att = torch.rand(b, n, hd, A * P, dtype=torch.double, requires_grad=True)
        inputs = (value, uv, off, att)
        fn = lambda *x: DeformableSum.apply(*x, None, None, None, None, None, order, hit.sum(-1), (hd, A, P), 2)  # noqa: E731
    else:
        q = torch.randn(b, n, c, dtype=torch.double, requires_grad=True)
        lin = [(torch.randn(*s, dtype=torch.double) * 0.3).requires_grad_()
               for s in ((hd * A * P * 2, c), (hd * A * P * 2,), (hd * A * P, c), (hd * A * P,))]
        inputs = (value, uv, q, *lin)
        fn = lambda x0, x1, *x: DeformableSum.apply(x0, x1, None, None, *x, order, hit.sum(-1), (hd, A, P), 2)  # noqa: E731
    assert torch.autograd.gradcheck(fn, inputs, atol=1e-6)


def test_cva_offsets_option_is_checked():
    with pytest.raises(ValueError, match="offsets"):
        CrossViewAttention(16, heads=2, offsets="pair")
