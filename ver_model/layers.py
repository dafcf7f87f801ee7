"""Transformer layers with PyTorch's parameters and function, without its copies on the training path."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class EncoderLayer(nn.TransformerEncoderLayer):
    """nn.TransformerEncoderLayer (batch_first) whose self-attention calls scaled_dot_product_attention on views of
    one packed projection.

    nn.MultiheadAttention's training path transposes batch-first inputs to (L, B, E), copies the packed
    q/k/v projection into a contiguous (3, L, B, E) tensor and reshapes each head again; this layer projects
    once and hands SDPA strided (B, heads, L, d) views. The same parameters (state dicts load either way) and
    the same function (a test checks outputs and gradients against the stock layer); the agent's MLTs and
    text encoder use it (docs/notebook/RESULTS.md). Evaluation without gradients takes the stock layer's fused path.
    """

    def _sa_block(self, x, attn_mask, key_padding_mask, is_causal=False):
        a = self.self_attn
        additive = attn_mask is not None and attn_mask.dim() == 4 and key_padding_mask is None   # (B, 1|H, L, L) float
        if (attn_mask is not None and not additive) or not a.batch_first or not a._qkv_same_embed_dim:
            return super()._sa_block(x, attn_mask, key_padding_mask, is_causal)
        b, n, e = x.shape
        h = a.num_heads
        qkv = F.linear(x, a.in_proj_weight, a.in_proj_bias).view(b, n, 3, h, e // h).permute(2, 0, 3, 1, 4)
        mask = attn_mask if additive else None
        if key_padding_mask is not None:      # the encoder turns a bool mask (True = pad) into an additive float one
            kp = key_padding_mask[:, None, None, :]
            mask = ~kp if kp.dtype == torch.bool else kp.to(x.dtype)
        o = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], attn_mask=mask,
                                           dropout_p=a.dropout if self.training else 0.0)
        return self.dropout1(a.out_proj(o.transpose(1, 2).reshape(b, n, e)))

    def forward_rows(self, x: torch.Tensor, start: int, mask: torch.Tensor | None = None) -> torch.Tensor:
        """The layer's output at rows x[:, start:] alone, each attending to every row of x (B, S, E), as
        `forward` gives them: the queries, the attention and the feed-forward of the other rows are not
        computed. For a last layer whose other rows nobody reads (the MLTs' text rows). mask: None, a bool
        (B, 1, 1|S, S) with True = attend, or an additive float (B, 1, 1|S, S). Pre-norm layers only."""
        a = self.self_attn
        if not self.norm_first or not a.batch_first or not a._qkv_same_embed_dim:
            raise ValueError("forward_rows needs a norm_first, batch_first layer with one packed projection")
        b, n, e = x.shape
        h = a.num_heads
        y = self.norm1(x)
        w, bias = a.in_proj_weight, a.in_proj_bias
        q = F.linear(y[:, start:], w[:e], bias[:e]).view(b, n - start, h, e // h).transpose(1, 2)
        kv = F.linear(y, w[e:], bias[e:]).view(b, n, 2, h, e // h).permute(2, 0, 3, 1, 4)
        if mask is not None and mask.shape[-2] != 1:
            mask = mask[..., start:, :]
        o = F.scaled_dot_product_attention(q, kv[0], kv[1], attn_mask=mask,
                                           dropout_p=a.dropout if self.training else 0.0)
        r = x[:, start:] + self.dropout1(a.out_proj(o.transpose(1, 2).reshape(b, n - start, e)))
        return r + self._ff_block(self.norm2(r))


class MemoryDecoderLayer(nn.TransformerDecoderLayer):
    """nn.TransformerDecoderLayer whose cross-attention never projects the memory.

    Per head h, the logit of query q against memory token m_j is q_h . (Wk_h m_j + bk_h) = (Wk_h^T q_h) . m_j
    plus a term that does not depend on j (the softmax cancels it), and the output sum_j p_j (Wv_h m_j + bv_h)
    is Wv_h (sum_j p_j m_j) + bv_h. So the queries are moved into the memory's space instead of the N memory
    tokens into the key and value spaces: the same function, the same parameters (state dicts load either way),
    but work and memory in heads x queries x N instead of 2 x dim x N plus the packed key/value copies (the cost
    of the detection and layout heads over the 57,600 cells of the 16x60x60 level; docs/notebook/RESULTS.md). With
    a mask, the stock path (the heads use none).
    """

    def _mha_block(self, x, mem, attn_mask, key_padding_mask, is_causal=False):
        if attn_mask is not None or key_padding_mask is not None or not self.multihead_attn.batch_first:
            return super()._mha_block(x, mem, attn_mask, key_padding_mask, is_causal)
        a = self.multihead_attn
        e, h = a.embed_dim, a.num_heads
        d = e // h
        b, nq, _ = x.shape
        wq, wk, wv = a.in_proj_weight.split(e)
        bq, _, bv = a.in_proj_bias.split(e)
        q = F.linear(x, wq, bq).view(b, nq, h, d).transpose(1, 2) * d ** -0.5       # (B, heads, Q, d)
        qm = q @ wk.view(h, d, e)                                                    # (B, heads, Q, E): in memory space
        p = (qm.reshape(b, h * nq, e) @ mem.transpose(1, 2)).softmax(-1)              # (B, heads*Q, N)
        p = F.dropout(p, a.dropout, self.training)
        ctx = (p @ mem).view(b, h, nq, e)                                             # (B, heads, Q, E)
        out = ctx @ wv.view(h, d, e).transpose(1, 2) + bv.view(h, 1, d)               # (B, heads, Q, d)
        return self.dropout2(a.out_proj(out.transpose(1, 2).reshape(b, nq, e)))
