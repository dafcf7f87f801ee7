"""The instruction encoder: a tokenizer trained offline (HF `tokenizers`, WordPiece) or loaded from a
local file the user names, and a transformer encoder trained from scratch -> E (B, L, C).

Words the vocabulary lacks map to [UNK]; an empty instruction is an error. A local BERT checkpoint
(the paper initialises from LXMERT/BERT) can replace the encoder: `BertTextEncoder(folder)` reads a
folder written by transformers' `save_pretrained` (config.json, weights, vocabulary), with its own
tokenizer, where the optional `transformers` package is installed; nothing is downloaded.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from .layers import EncoderLayer

SPECIAL = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"]


def train_tokenizer(texts, vocab_size: int = 2000, out: str | Path | None = None):
    """A WordPiece tokenizer trained on `texts` (seconds for the R2R training instructions)."""
    try:
        from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, trainers
    except ImportError:
        import tokenizers

        raise ImportError(f"train_tokenizer needs the training API of HF tokenizers 0.x (tokenizers.trainers); the "
                          f"installed {tokenizers.__version__} has none: pip install 'tokenizers>=0.15,<1' "
                          f"(pyproject.toml pins it), or load a trained tokenizer file with load_tokenizer") from None

    tok = Tokenizer(models.WordPiece(unk_token="[UNK]"))
    tok.normalizer = normalizers.BertNormalizer(lowercase=True)
    tok.pre_tokenizer = pre_tokenizers.BertPreTokenizer()
    tok.train_from_iterator(list(texts), trainers.WordPieceTrainer(vocab_size=vocab_size, special_tokens=SPECIAL))
    if out is not None:
        from ver_sim.io import atomic_path

        with atomic_path(out) as tmp:
            tok.save(str(tmp))
    return tok


def load_tokenizer(path: str | Path):
    from tokenizers import Tokenizer

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no tokenizer file (train one with ver_model.text.train_tokenizer)")
    return Tokenizer.from_file(str(path))


def encode(tok, texts: list[str], max_len: int = 80) -> tuple[torch.Tensor, torch.Tensor]:
    """-> ids (B, L) long with [CLS] first, mask (B, L) bool (True = a token)."""
    for i, t in enumerate(texts):
        if not t or not t.strip():
            raise ValueError(f"instruction {i} is empty")
    cls_id, pad_id = tok.token_to_id("[CLS]"), tok.token_to_id("[PAD]")
    rows = [[cls_id] + tok.encode(t).ids[: max_len - 1] for t in texts]
    ids = torch.full((len(rows), max(len(r) for r in rows)), pad_id, dtype=torch.long)
    for i, r in enumerate(rows):
        ids[i, : len(r)] = torch.tensor(r)
    return ids, ids != pad_id


MAX_CLAUSES = 16                 # clause indices past this share the last embedding


def clause_index(ids: torch.Tensor, separators: torch.Tensor) -> torch.Tensor:
    """The clause of every token (B, L) long: the number of separator tokens (ids in `separators`) before it,
    so a separator closes its own clause; clipped to MAX_CLAUSES - 1."""
    sep = torch.isin(ids, separators).long()
    return (sep.cumsum(1) - sep).clamp(max=MAX_CLAUSES - 1)


class TextEncoder(nn.Module):
    """ids (B, L), mask (B, L) -> E (B, L, dim): embeddings + positions + a transformer encoder.

    With `clause_separators` (token ids that end a clause: ",", ".", "and", "then"), every word also gets an
    embedding of the index of its clause (the sub-instructions of Hong et al. 2020's sub-instruction-aware VLN,
    split here by punctuation and conjunctions): a departure from the paper, whose text encoder is BERT's."""

    def __init__(self, vocab_size: int, dim: int, layers: int = 2, heads: int = 4, max_len: int = 128,
                 dropout: float = 0.1, clause_separators: tuple[int, ...] = ()):
        super().__init__()
        self.tok = nn.Embedding(vocab_size, dim)
        self.pos = nn.Embedding(max_len, dim)
        if clause_separators:
            self.clause = nn.Embedding(MAX_CLAUSES, dim)
            nn.init.normal_(self.clause.weight, std=0.02)
            sep = torch.tensor(sorted(clause_separators), dtype=torch.long)
            self.register_buffer("separators", sep, persistent=False)
        layer = EncoderLayer(dim, heads, 2 * dim, dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers)
        self.norm = nn.LayerNorm(dim)

    def forward(self, ids, mask, clause_ids=None):
        """clause_ids (B, L): the tokens whose clauses count (default ids; MLM passes the unmasked ones)."""
        if ids.shape[1] > self.pos.num_embeddings:
            raise ValueError(f"an instruction of {ids.shape[1]} tokens is longer than the text encoder's "
                             f"{self.pos.num_embeddings} positions (AgentConfig.max_text_len; train_nav.py gives it at "
                             f"least the longest training instruction): shorten it, or train an agent on instructions "
                             f"this long")
        pos = torch.arange(ids.shape[1], device=ids.device)[None]
        x = self.tok(ids) + self.pos(pos)
        if hasattr(self, "clause"):
            x = x + self.clause(clause_index(ids if clause_ids is None else clause_ids, self.separators))
        return self.norm(self.encoder(x, src_key_padding_mask=~mask))


class BertTextEncoder(nn.Module):
    """A local BERT checkpoint -> E (B, L, dim) through a linear projection; its tokenizer comes along."""

    def __init__(self, path: str | Path, dim: int):
        super().__init__()
        try:
            from transformers import AutoModel, AutoTokenizer
        except ImportError:
            raise ImportError("a BERT text encoder needs the optional `transformers` package (pip install transformers)") from None
        path = Path(path)
        if not (path / "config.json").exists():
            raise FileNotFoundError(f"{path}: no config.json; give a local folder written by transformers' save_pretrained "
                                    f"(nothing is downloaded)")
        self.tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
        self.bert = AutoModel.from_pretrained(str(path), local_files_only=True)
        self.proj = nn.Linear(self.bert.config.hidden_size, dim)
        self.vocab_size = len(self.tokenizer)
        self.mask_id = self.tokenizer.mask_token_id

    def encode_text(self, texts: list[str], max_len: int = 80) -> tuple[torch.Tensor, torch.Tensor]:
        for i, t in enumerate(texts):
            if not t or not t.strip():
                raise ValueError(f"instruction {i} is empty")
        tok = self.tokenizer(texts, padding=True, truncation=True, max_length=max_len, return_tensors="pt")
        return tok["input_ids"], tok["attention_mask"].bool()

    def forward(self, ids, mask, clause_ids=None):
        """clause_ids (B, L): the tokens whose clauses count (default ids; MLM passes the unmasked ones)."""
        return self.proj(self.bert(input_ids=ids, attention_mask=mask.long()).last_hidden_state)
