"""Observation encoders of ReactVLA: each turns one input into a sequence of tokens.

Paper configuration: a frozen SigLIP2 image encoder (256 tokens of width 1152 per camera)
and the text layers of SmolVLM (width 2048), both from ``transformers`` with
``from_pretrained`` on a local path. Light configuration, with nothing to download: a
per-camera ResNet-18 with GroupNorm trained from scratch, whose final feature map becomes
the camera's tokens, and a learned embedding of the instruction's words.
"""

from __future__ import annotations

import re

import torch
from torch import nn

from ..common.vision import ResNet18GN  # noqa: F401  (re-exported: the light encoder)


class SiglipEncoder(nn.Module):
    """Frozen SigLIP(2) vision tower: (B, 3, 256, 256) in [0, 1] -> (B, 256, 1152) tokens.

    ``path`` is a local folder or hub id for ``SiglipVisionModel.from_pretrained``; with
    ``config`` instead, a randomly initialised model of that configuration (tests).
    """

    def __init__(self, path: str | None = None, config=None):
        super().__init__()
        from transformers import SiglipVisionConfig, SiglipVisionModel

        if path is not None:
            self.model = SiglipVisionModel.from_pretrained(path)
        else:
            self.model = SiglipVisionModel(config or SiglipVisionConfig())
        self.model.requires_grad_(False).eval()
        self.width = self.model.config.hidden_size

    def train(self, mode: bool = True):
        super().train(mode)
        self.model.eval()  # frozen: always in inference mode
        return self

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        # SigLIP's processor normalises with mean 0.5 and std 0.5, i.e. to [-1, 1]. The
        # model may compute in bfloat16 (ReactVLA.encoders_in); its tokens are float32.
        dtype = next(self.model.parameters()).dtype
        pixels = (images * 2.0 - 1.0).to(dtype)
        return self.model(pixel_values=pixels).last_hidden_state.float()


def words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


class InstructionEmbedding(nn.Module):
    """One token per instruction: the mean of learned embeddings of its words.

    The vocabulary is the words of the instructions seen in training (stored in the
    checkpoint's config); an unseen word maps to a shared unknown-word embedding.
    """

    def __init__(self, instructions: tuple[str, ...], width: int):
        super().__init__()
        vocabulary = sorted({word for text in instructions for word in words(text)})
        self.index = {word: i + 1 for i, word in enumerate(vocabulary)}  # 0: unknown
        self.embedding = nn.EmbeddingBag(len(self.index) + 1, width, mode="mean")
        self.width = width

    def token_ids(self, texts: list[str], device: torch.device):
        ids, offsets = [], []
        for text in texts:
            offsets.append(len(ids))
            ids.extend(self.index.get(word, 0) for word in words(text) or ["<empty>"])
        return (torch.tensor(ids, dtype=torch.long, device=device),
                torch.tensor(offsets, dtype=torch.long, device=device))

    def forward(self, texts: list[str], device: torch.device) -> torch.Tensor:
        ids, offsets = self.token_ids(texts, device)
        return self.embedding(ids, offsets).unsqueeze(1)  # (B, 1, width)


class ByteTokenizer:
    """UTF-8 bytes as token ids: stands in for a real tokenizer with tiny test models."""

    def __call__(self, texts: list[str], max_length: int):
        rows = [list(text.encode())[:max_length] for text in texts]
        ids = torch.zeros(len(rows), max_length, dtype=torch.long)
        mask = torch.zeros(len(rows), max_length, dtype=torch.long)
        for i, row in enumerate(rows):
            ids[i, : len(row)] = torch.tensor(row, dtype=torch.long)
            mask[i, : len(row)] = 1
        return ids, mask


class SmolVLMTextEncoder(nn.Module):
    """Frozen text layers of SmolVLM: instruction -> (B, max_tokens, 2048) tokens, padding
    zeroed. ``path``: a SmolVLM checkpoint folder (its tokenizer and the text model inside
    it); with ``config`` (a ``LlamaConfig``) instead, a random model and byte tokens (tests).
    """

    def __init__(self, path: str | None = None, config=None, max_tokens: int = 48):
        super().__init__()
        from transformers import AutoModel, AutoTokenizer, LlamaModel

        self.max_tokens = max_tokens
        if path is not None:
            model = AutoModel.from_pretrained(path)
            self.model = getattr(getattr(model, "model", model), "text_model", model)
            self._tokenizer = AutoTokenizer.from_pretrained(path)
        else:
            self.model = LlamaModel(config)
            self._tokenizer = None
        self.model.requires_grad_(False).eval()
        self.width = self.model.config.hidden_size

    def train(self, mode: bool = True):
        super().train(mode)
        self.model.eval()
        return self

    def tokenize(self, texts: list[str]):
        if self._tokenizer is None:
            return ByteTokenizer()(texts, self.max_tokens)
        batch = self._tokenizer(texts, padding="max_length", truncation=True,
                                max_length=self.max_tokens, return_tensors="pt")
        return batch["input_ids"], batch["attention_mask"]

    @torch.no_grad()
    def forward(self, texts: list[str], device: torch.device) -> torch.Tensor:
        ids, mask = (tensor.to(device) for tensor in self.tokenize(texts))
        hidden = self.model(input_ids=ids, attention_mask=mask).last_hidden_state.float()
        return hidden * mask.unsqueeze(-1).to(hidden.dtype)
