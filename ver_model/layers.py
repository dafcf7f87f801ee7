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
    text encoder use it (benchmarks/RESULTS.md). Evaluation without gradients takes the stock layer's fused path.
    """

    def _sa_block(self, x, attn_mask, key_padding_mask, is_causal=False):
        a = self.self_attn
        if attn_mask is not None or not a.batch_first or not a._qkv_same_embed_dim:
            return super()._sa_block(x, attn_mask, key_padding_mask, is_causal)
        b, n, e = x.shape
        h = a.num_heads
        qkv = F.linear(x, a.in_proj_weight, a.in_proj_bias).view(b, n, 3, h, e // h).permute(2, 0, 3, 1, 4)
        mask = None
        if key_padding_mask is not None:      # the encoder turns a bool mask (True = pad) into an additive float one
            kp = key_padding_mask[:, None, None, :]
            mask = ~kp if kp.dtype == torch.bool else kp.to(x.dtype)
        o = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], attn_mask=mask,
                                           dropout_p=a.dropout if self.training else 0.0)
        return self.dropout1(a.out_proj(o.transpose(1, 2).reshape(b, n, e)))
