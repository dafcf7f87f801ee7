"""Volume state estimation and episodic memory: the equations' shapes and identities."""
import torch

from ver_model.memory import BatchMemory, GlobalActionHead, pillar_embeddings, view_embeddings
from ver_model.state import (VolumeStateEstimator, candidate_cells, centernet_focal, gaussian_heatmap,
                             local_action_probs, neighbourhood, p3d)


def test_height_groups_and_full_attention_give_the_same_shapes():
    torch.manual_seed(0)
    text, mask = torch.randn(2, 5, 16), torch.ones(2, 5, dtype=torch.bool)
    vol = torch.randn(2, 16, 4, 15, 15)
    for groups in (True, False):
        est = VolumeStateEstimator(16, layers=1, heads=2, height_groups=groups).eval()
        logits, feats = est(text, mask, vol)
        assert logits.shape == (2, 4, 15, 15) and feats.shape == (2, 16, 4, 15, 15)
        assert torch.allclose(p3d(logits).sum((1, 2, 3)), torch.ones(2))
        # padded extra tokens (REVERIE objects) change nothing of the real ones
        extra = torch.randn(2, 4, 3, 16)
        m = torch.tensor([[True, True, False], [True, False, False]])
        _, _, out = est(text, mask, vol, extra=extra, extra_mask=m)
        _, _, out1 = est(text[:1], mask[:1], vol[:1], extra=extra[:1, :, :2])
        torch.testing.assert_close(out[:1, :, :2], out1, atol=1e-5, rtol=1e-4)


def test_neighbourhoods():
    assert len(neighbourhood(9)) == 9 and (0, 0) in neighbourhood(9) and (-1, -1) in neighbourhood(9)
    assert len(neighbourhood(4)) == 4 and len(neighbourhood(25)) == 25


def test_local_action_probabilities_sum_the_neighbourhood():
    p = torch.zeros(1, 2, 15, 15)
    p[0, :, 7, 7] = 0.25            # mass around the centre: the current viewpoint (STOP)
    p[0, :, 7, 12] = 0.25           # and at a candidate 5 cells to the +x side
    p = p / p.sum()
    cells = torch.tensor([[[7, 7], [7, 11], [2, 2]]])
    probs = local_action_probs(p, cells, torch.tensor([[True, True, True]]), omega=9)
    assert torch.allclose(probs, torch.tensor([[0.5, 0.5, 0.0]]))
    # a masked candidate gets nothing and the rest renormalise
    probs = local_action_probs(p, cells, torch.tensor([[True, False, True]]), omega=9)
    assert torch.allclose(probs, torch.tensor([[1.0, 0.0, 0.0]]))


def test_candidate_cells_follow_the_grid():
    cells = candidate_cells(torch.tensor([[[0.0, 0.0], [5.9, -5.9], [20.0, 0.0]]]), (-6, -6), (6, 6), (15, 15))
    assert cells.tolist() == [[[7, 7], [0, 14], [7, 14]]]


def test_heatmap_and_focal_loss():
    h = gaussian_heatmap(torch.tensor([[3, 4]]), (2, 15, 15), sigma=3.0)
    assert h.shape == (1, 2, 15, 15) and h[0, 0, 3, 4] == 1 and h[0, 1, 3, 4] == 1 and h[0, 0, 3, 7] < 1
    good = h.clamp(1e-4, 1 - 1e-4)
    bad = torch.full_like(h, 0.5)
    assert centernet_focal(good, h) < centernet_focal(bad, h)


def test_memory_averages_a_node_seen_again_and_pools_pillars():
    vol = torch.zeros(1, 4, 2, 15, 15)
    vol[0, :, :, 7, 7] = 9.0
    e = pillar_embeddings(vol, torch.tensor([[[7, 7], [0, 0]]]), omega=9)
    assert e.shape == (1, 2, 4)
    assert torch.allclose(e[0, 0], torch.ones(4)) and torch.allclose(e[0, 1], torch.zeros(4))   # 9 / 9 cells; corner: 0
    vol[0, :, 0, 8, 8], vol[0, :, 1, 0, 1] = -50.0, 3.0          # max: over the cells inside Omega and all heights
    e = pillar_embeddings(vol, torch.tensor([[[7, 7], [0, 0]]]), omega=9, pool="max")
    assert torch.allclose(e[0, 0], torch.full((4,), 9.0)) and torch.allclose(e[0, 1], torch.full((4,), 3.0))
    assert (pillar_embeddings(vol, torch.tensor([[[40, 40]]]), pool="max") == 0).all()   # wholly outside: zeros
    m = BatchMemory(2, 1)
    # episode 0 sees nodes 0 (current), 1, 2; episode 1 sees 0, 1 (its third entry is padding)
    m.update(torch.tensor([[0, 1, 2], [0, 1, -1]]), torch.tensor([[True, True, True], [True, True, False]]),
             torch.tensor([[[1.0], [2.0], [3.0]], [[7.0], [8.0], [9.0]]]), 3)
    # episode 0 moves to node 1 and sees 0 and 3 again/new; episode 1 has ended (its update is masked)
    m.update(torch.tensor([[1, 0, 3], [1, 0, -1]]), torch.tensor([[True, True, True], [False, False, False]]),
             torch.tensor([[[4.0], [5.0], [6.0]], [[0.0], [0.0], [0.0]]]), 4)
    torch.testing.assert_close(m.embeddings(4)[..., 0], torch.tensor([[3.0, 3.0, 3.0, 6.0], [7.0, 8.0, 0.0, 0.0]]))
    m.reset_rows(torch.tensor([False, True]))
    assert (m.embeddings(4)[1] == 0).all() and (m.embeddings(4)[0, 0] == 3.0).all()


def test_view_embeddings_see_what_lies_past_a_candidate_and_nothing_behind_it():
    """The 0.8 m grid of 15 x 15 cells centred on the viewpoint: one feature 4 m along +x (cell (7, 12)),
    another 3.2 m along +y (cell (11, 7)). A candidate 1.5 m along +x sees the first in its cone (1 of
    the cone's cells), not the second; a candidate beyond the feature, behind the viewpoint, at the
    viewpoint itself or on the other axis sees nothing of the first."""
    lo, hi = (-6.0, -6.0, -1.5), (6.0, 6.0, 2.0)
    vol = torch.zeros(2, 2, 4, 15, 15)
    vol[:, 0, :, 7, 12] = 1.0
    vol[:, 1, :, 11, 7] = 1.0
    rel = torch.tensor([[1.5, 0, 0], [5.0, 0, 0], [-1.5, 0, 0], [0, 0, 0], [0, 1.5, 0.3]]).expand(2, -1, -1)
    v = view_embeddings(vol, rel, lo, hi, 20.0)
    assert v.shape == (2, 5, 2) and torch.equal(v[0], v[1])
    assert v[0, 0, 0] > 0 and v[0, 0, 1] == 0                     # past the +x candidate: the first feature only
    assert (v[0, 1:4] == 0).all()                                 # past it, behind, at the viewpoint: nothing
    assert v[0, 4, 0] == 0 and v[0, 4, 1] > 0                     # the +y candidate: the second only
    # the mean over the cone: the +x cone of 20 degrees from 1.5 m holds n cells, of which the feature is one
    cy = cx = -6.0 + (torch.arange(15) + 0.5) * 0.8
    gy, gx = torch.meshgrid(cy, cx, indexing="ij")
    n = ((torch.atan2(gy, gx).abs() <= torch.deg2rad(torch.tensor(20.0))) & (torch.hypot(gx, gy) >= 1.5)).sum()
    torch.testing.assert_close(v[0, 0, 0], 1.0 / n)


def test_global_action_and_fusion():
    torch.manual_seed(0)
    head = GlobalActionHead(8, layers=1, heads=2)
    node_mask = torch.tensor([[True, True, True, False]])
    p_g = head.global_probs(torch.randn(1, 3, 8), torch.ones(1, 3, dtype=torch.bool), torch.randn(1, 4, 8), node_mask)
    assert torch.allclose(p_g.sum(), torch.tensor(1.0)) and p_g[0, 3] == 0
    w = torch.sigmoid(head.w_g)
    # the paper's Eq. (9): current node 0 (STOP 0.4), candidate node 1 (0.6); node 2 is a visited backtrack
    slots, valid = torch.tensor([[0, 1]]), torch.tensor([[True, True]])
    visited, cur = torch.tensor([[True, False, True, False]]), torch.tensor([0])
    fused, legal = head.fuse(p_g, torch.tensor([[0.4, 0.6]]), slots, valid, node_mask, visited, cur, "paper")
    want = w * p_g + (1 - w) * torch.tensor([[0.4, 0.6, 0.4, 0.0]])
    torch.testing.assert_close(fused, want / want.sum())
    assert legal.tolist() == node_mask.tolist()
    # masked: visited node 2 is not legal; p_g over the legal nodes only, as the agent computes it
    from ver_model.memory import legal_nodes

    legal = legal_nodes(node_mask, visited, cur)
    assert legal.tolist() == [[True, True, False, False]]
    p_g = torch.tensor([[0.5, 0.5, 0.0, 0.0]])
    fused, _ = head.fuse(p_g, torch.tensor([[0.4, 0.6]]), slots, valid, node_mask, visited, cur, "masked")
    torch.testing.assert_close(fused, w * p_g + (1 - w) * torch.tensor([[0.4, 0.6, 0.0, 0.0]]))


def test_masked_fusion_lets_a_confident_stop_reach_one_and_routes_backtracking():
    """At the goal with p_g and p2d sure of STOP, the fused STOP is 1 in the masked form; the paper's
    form caps it, since every node that is not a candidate receives the local STOP value."""
    head = GlobalActionHead(8, layers=1, heads=2)
    v = 7
    node_mask = torch.ones(1, v, dtype=torch.bool)
    visited = torch.zeros(1, v, dtype=torch.bool)
    visited[0, :3] = True                                   # nodes 0-2 visited, 2 is the current one
    cur = torch.tensor([2])
    slots, valid = torch.tensor([[2, 1, 3]]), torch.ones(1, 3, dtype=torch.bool)     # candidates: 1 (visited), 3
    p_g = torch.zeros(1, v)
    p_g[0, 2] = 1.0
    stop = torch.tensor([[1.0, 0.0, 0.0]])
    masked, _ = head.fuse(p_g, stop, slots, valid, node_mask, visited, cur, "masked")
    paper, _ = head.fuse(p_g, stop, slots, valid, node_mask, visited, cur, "paper")
    assert masked[0, 2] > 0.999 and paper[0, 2] < 0.5
    # going back (the visited candidate 1) becomes mass on the unvisited nodes that are not candidates (4, 5, 6)
    back = torch.tensor([[0.0, 1.0, 0.0]])
    p_g = torch.full((1, v), 0.0)
    p_g[0, 3] = 1.0
    fused, legal = head.fuse(p_g, back, slots, valid, node_mask, visited, cur, "masked")
    w = torch.sigmoid(head.w_g)
    torch.testing.assert_close(fused[0, 4:], (1 - w) * torch.full((3,), 1 / 3))
    assert fused[0, 1] == 0 and not legal[0, 1]


def test_revisit_fusion_keeps_going_back_legal_and_copies_no_stop():
    """"revisit": a visited candidate keeps its local mass (the agent can walk back), a visited node that is no
    candidate takes only p_g's, and a confident STOP still reaches one."""
    head = GlobalActionHead(8, layers=1, heads=2)
    v = 5
    node_mask = torch.ones(1, v, dtype=torch.bool)
    visited = torch.tensor([[True, True, True, False, False]])           # 0-2 visited, 2 is the current one
    cur = torch.tensor([2])
    slots, valid = torch.tensor([[2, 1, 3]]), torch.ones(1, 3, dtype=torch.bool)     # candidates: 1 (visited), 3
    w = torch.sigmoid(head.w_g)
    p_g = torch.tensor([[0.1, 0.2, 0.3, 0.3, 0.1]])
    fused, legal = head.fuse(p_g, torch.tensor([[0.2, 0.5, 0.3]]), slots, valid, node_mask, visited, cur, "revisit")
    assert legal.tolist() == node_mask.tolist()
    torch.testing.assert_close(fused, w * p_g + (1 - w) * torch.tensor([[0.0, 0.5, 0.2, 0.3, 0.0]]))
    stop = torch.tensor([[1.0, 0.0, 0.0]])
    p_g = torch.zeros(1, v)
    p_g[0, 2] = 1.0
    fused, _ = head.fuse(p_g, stop, slots, valid, node_mask, visited, cur, "revisit")
    assert fused[0, 2] > 0.999


def test_tokenizer_and_text_encoder(tmp_path):
    import pytest

    from ver_model.text import TextEncoder, encode, load_tokenizer, train_tokenizer

    texts = ["Walk past the sofa and stop by the bed.", "Turn left, enter the kitchen and wait by the sink."] * 20
    train_tokenizer(texts, vocab_size=200, out=tmp_path / "tok.json")
    tok = load_tokenizer(tmp_path / "tok.json")
    ids, mask = encode(tok, ["walk past the piano", "turn left"])
    assert ids[0, 0] == tok.token_to_id("[CLS]")
    assert tok.decode(ids[0].tolist()).startswith("walk past the")
    # a character never seen in training maps to [UNK]
    assert tok.token_to_id("[UNK]") in encode(tok, ["walk to the ☃"])[0][0].tolist()
    assert mask[1].sum() < mask[0].sum()
    e = TextEncoder(tok.get_vocab_size(), 16, layers=1, heads=2)(ids, mask)
    assert e.shape == (2, ids.shape[1], 16)
    with pytest.raises(ValueError, match="empty"):
        encode(tok, ["  "])


def test_egocentric_frame_follows_the_simulator_heading():
    """Heading 0 faces +y, positive turns right (clockwise seen from above): forward, right, up."""
    import math

    from ver_model.state import egocentric, egocentric_cells

    pts = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.5], [0.0, -1.0, 0.0]])
    torch.testing.assert_close(egocentric(pts, torch.tensor(0.0)), torch.tensor([[1.0, 0, 0], [0, 1, 0.5], [-1, 0, 0]]))
    facing_x = egocentric(pts, torch.tensor(math.pi / 2))            # facing +x: +x ahead, -y on the right
    torch.testing.assert_close(facing_x, torch.tensor([[0.0, -1, 0], [1, 0, 0.5], [0, 1, 0]]), atol=1e-6, rtol=0)
    cells = egocentric_cells((4, 15, 15), (-6, -6, -1.5), (6, 6, 2.0), torch.tensor([0.0, math.pi]))
    assert cells.shape == (2, 4, 15, 15, 3)
    torch.testing.assert_close(cells[1, ..., :2], -cells[0, ..., :2])   # turning round mirrors forward and right


def test_encoder_layer_is_the_stock_encoder_layer():
    """The agent's transformer layer (self-attention on views of one packed projection) computes what
    nn.TransformerEncoderLayer computes with the same state dict: outputs and gradients, with padded keys."""
    from torch import nn

    from ver_model.layers import EncoderLayer
    torch.manual_seed(5)
    stock = nn.TransformerEncoder(nn.TransformerEncoderLayer(16, 4, 32, 0.0, batch_first=True, norm_first=True), 2,
                                  enable_nested_tensor=False)
    ours = nn.TransformerEncoder(EncoderLayer(16, 4, 32, 0.0, batch_first=True, norm_first=True), 2,
                                 enable_nested_tensor=False)
    ours.load_state_dict(stock.state_dict(), strict=True)
    x = torch.randn(3, 9, 16, requires_grad=True)
    pad = torch.zeros(3, 9, dtype=torch.bool)
    pad[0, 6:] = True
    pad[2, 8] = True
    probe = torch.randn(3, 9, 16)
    outs = [m.train()(x, src_key_padding_mask=pad) for m in (stock, ours)]
    grads = [torch.autograd.grad((o * probe).sum(), [x, *m.parameters()]) for o, m in zip(outs, (stock, ours))]
    assert torch.allclose(outs[0], outs[1], atol=1e-5)
    assert all(torch.allclose(a, b, atol=1e-4, rtol=1e-4) for a, b in zip(*grads))
    # a padded key changes nothing: the real tokens' outputs do not depend on it
    x2 = x.detach().clone()
    x2[0, 7] = 100.0
    assert torch.allclose(ours(x2, src_key_padding_mask=pad)[0, :6], outs[1][0, :6].detach(), atol=1e-5)


def test_the_memory_keeps_each_nodes_last_visit_step():
    """DUET's graph step ids: a node's last visit (1-based), 0 for one never visited; a finished episode's
    step count stops; a refilled slot starts again from 0."""
    m = BatchMemory(2, 4)
    m.visit(torch.tensor([0, 1]), torch.tensor([True, True]), 3)
    m.visit(torch.tensor([2, 0]), torch.tensor([True, False]), 3)       # episode 1 has ended
    m.visit(torch.tensor([0, 0]), torch.tensor([True, False]), 4)       # episode 0 returns to node 0
    assert m.visit_steps(4).tolist() == [[3, 0, 2, 0], [0, 1, 0, 0]]
    m.reset_rows(torch.tensor([False, True]))
    m.visit(torch.tensor([0, 3]), torch.tensor([True, True]), 4)
    assert m.visit_steps(4).tolist() == [[4, 0, 2, 0], [0, 0, 0, 1]]


def test_graph_attention_bias_of_zero_is_the_plain_mlt_and_a_bias_moves_attention():
    """The graph-aware path (the layers' own blocks with an additive mask) computes what the encoder
    computes when the bias is zero, padding included, in training (gradients) and in evaluation; a
    bias against one node changes the others' outputs."""
    from ver_model.state import MLT

    torch.manual_seed(0)
    mlt = MLT(16, layers=2, heads=2, ffn=32, dropout=0.0)
    text, tmask = torch.randn(2, 5, 16), torch.tensor([[True] * 5, [True] * 3 + [False] * 2])
    nodes, nmask = torch.randn(2, 4, 16), torch.tensor([[True] * 4, [True] * 3 + [False]])
    zero = torch.zeros(2, 4, 4)
    for train in (True, False):
        mlt.train(train)
        with torch.set_grad_enabled(train):
            plain = mlt(text, tmask, nodes, nmask)
            biased = mlt(text, tmask, nodes, nmask, token_bias=zero)
        torch.testing.assert_close(biased[nmask], plain[nmask], rtol=1e-5, atol=1e-5)
    bias = zero.clone()
    bias[:, :, 0] = -30.0                        # no node attends to node 0
    moved = mlt(text, tmask, nodes, nmask, token_bias=bias)
    assert not torch.allclose(moved[:, 1:3], plain[:, 1:3], atol=1e-3)
    head = GlobalActionHead(16, layers=1, heads=2, graph_attention=True)
    assert head.bias(torch.ones(2, 4, 4)).abs().max() == 0        # starts neutral: weight and bias zero
    assert GlobalActionHead(16, layers=1, heads=2).bias(torch.ones(2, 4, 4)) is None


def test_mlt_skips_the_text_rows_of_its_last_layer_and_computes_the_same_tokens():
    """The token outputs of the MLT, whose last layer computes the token rows alone (forward_rows), are those of
    the whole encoder (the path of return_text=True), outputs and gradients, in training and in evaluation,
    with padded text and tokens, with and without the graph bias; forward_rows of one layer is the layer's own
    output at those rows."""
    from torch import nn

    from ver_model.layers import EncoderLayer
    from ver_model.state import MLT

    torch.manual_seed(3)
    mlt = MLT(16, layers=2, heads=4, ffn=32, dropout=0.0)
    text, tmask = torch.randn(3, 7, 16, requires_grad=True), torch.ones(3, 7, dtype=torch.bool)
    tmask[1, 4:] = False
    nodes, nmask = torch.randn(3, 5, 16, requires_grad=True), torch.ones(3, 5, dtype=torch.bool)
    nmask[2, 3:] = False
    probe = torch.randn(3, 5, 16)
    for bias in (None, torch.randn(3, 5, 5)):
        for train in (True, False):
            mlt.train(train)
            full = mlt(text, tmask, nodes, nmask, return_text=True, token_bias=bias)[0]
            rows = mlt(text, tmask, nodes, nmask, token_bias=bias)
            torch.testing.assert_close(rows[nmask], full[nmask], rtol=1e-5, atol=1e-5)
            if train:
                params = [text, nodes, *mlt.parameters()]
                g_full = torch.autograd.grad((full * probe)[nmask].sum(), params, allow_unused=True)
                g_rows = torch.autograd.grad((rows * probe)[nmask].sum(), params, allow_unused=True)
                for a, b in zip(g_full, g_rows):
                    if a is None:
                        assert b is None or b.abs().max() == 0
                    else:
                        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)
    layer = EncoderLayer(16, 4, 32, 0.0, batch_first=True, norm_first=True).eval()
    x = torch.randn(2, 9, 16)
    pad = torch.zeros(2, 9, dtype=torch.bool)
    pad[0, 7:] = True
    whole = nn.TransformerEncoder(layer, 1, enable_nested_tensor=False)(x, src_key_padding_mask=pad)
    torch.testing.assert_close(layer.forward_rows(x, 4, ~pad[:, None, None, :]), whole[:, 4:], rtol=1e-5, atol=1e-5)


def test_the_agent_without_volume_state_pools_its_pillars_before_projecting_and_gets_the_same_decision():
    """Without the volume-state MLT the agent averages the raw VER over each pillar and projects the means
    (pool_before_projection); projecting every cell first and then averaging gives the same step outputs and
    the same gradients (the projection is affine, a pillar mean a convex combination)."""
    from ver_model.agent import AgentConfig, VERAgent

    torch.manual_seed(0)
    agent = VERAgent(AgentConfig(dim=16, feat_dim=6, vocab_size=20, state_layers=1, global_layers=1, text_layers=1,
                                 heads=2, dropout=0.0, use_volume_state=False))
    b, nc, nv = 3, 4, 7
    obs = {"features": torch.randn(b, 6, 4, 15, 15), "tokens": torch.randint(2, 20, (b, 9)),
           "active": torch.tensor([True, True, False]), "current": torch.tensor([0, 2, 1]),
           "position": torch.zeros(b, 3), "heading": torch.tensor([0.0, 1.0, -2.0]),
           "cand_pos": torch.randn(b, nc, 3) * 4, "cand_node": torch.tensor([[1, 2, 3, 4], [0, 3, 5, -1], [0, 2, -1, -1]]),
           "cand_mask": torch.tensor([[True] * 4, [True] * 3 + [False], [True] * 2 + [False] * 2]),
           "node_pos": torch.randn(b, nv, 3), "node_visited": torch.zeros(b, nv, dtype=torch.bool),
           "node_mask": torch.ones(b, nv, dtype=torch.bool), "node_dist": torch.rand(b, nv) * 5,
           "node_hops": torch.randint(0, 3, (b, nv)).float(), "travelled": torch.zeros(b)}
    obs["tokens"][1, 6:] = 0
    obs["node_visited"][torch.arange(b), obs["current"]] = True
    outs, grads = [], []
    for first in (True, False):
        agent.pool_before_projection = first
        agent.zero_grad()
        d = agent.step(agent.start(obs), obs)
        loss = -(d["p_hat"][obs["active"]].clamp(min=1e-8).log() * d["legal"][obs["active"]]).sum()
        loss.backward()
        outs.append(d)
        grads.append({n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None})
    agent.pool_before_projection = True
    for key in ("p_hat", "p_g", "p2d"):
        torch.testing.assert_close(outs[0][key], outs[1][key], rtol=1e-5, atol=1e-6)
    assert grads[0].keys() == grads[1].keys() and "proj.weight" in grads[0]
    for n in grads[0]:
        torch.testing.assert_close(grads[0][n], grads[1][n], rtol=1e-4, atol=1e-6)
