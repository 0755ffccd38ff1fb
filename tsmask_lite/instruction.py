"""A word-level instruction tokenizer with a closed vocabulary (the lite VLM's text input).

The paper tokenizes the instruction with its backbone's tokenizer (Qwen2.5). With no pretrained
model to download, the course's lite VLM uses the words of its task suite: lower-cased words split
on anything that is not a letter or digit, id 0 for padding, id 1 for a word outside the vocabulary.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from typing import Any

import torch

PAD, UNK = "<pad>", "<unk>"
PAD_ID, UNK_ID = 0, 1
_WORD = re.compile(r"[a-z0-9]+")


def split_words(text: str) -> list[str]:
    """Lower-case ``text`` and split it into words of letters and digits."""
    if not isinstance(text, str):
        raise TypeError(f"an instruction must be a str, got {type(text).__name__}")
    return _WORD.findall(text.lower())


class WordTokenizer:
    """Closed-vocabulary word tokenizer: ``encode`` gives ids (batch, max_len) and a padding mask."""

    def __init__(self, words: Sequence[str], max_len: int = 16) -> None:
        words = list(dict.fromkeys(words))
        reserved = {PAD, UNK} & set(words)
        if reserved:
            raise ValueError(f"the vocabulary may not contain the reserved tokens {sorted(reserved)}")
        if max_len < 1:
            raise ValueError(f"max_len must be positive, got {max_len}")
        self.vocabulary = [PAD, UNK, *words]
        self.index = {w: i for i, w in enumerate(self.vocabulary)}
        self.max_len = max_len

    @classmethod
    def from_texts(cls, texts: Iterable[str], max_len: int | None = None) -> WordTokenizer:
        """Build the vocabulary from example instructions (sorted, so it does not depend on order)."""
        split = [split_words(t) for t in texts]
        if not split:
            raise ValueError("give at least one instruction to build a vocabulary from")
        longest = max(len(s) for s in split)
        return cls(sorted({w for s in split for w in s}), max_len=max_len or max(longest, 1))

    @property
    def size(self) -> int:
        """Number of ids, padding and unknown included."""
        return len(self.vocabulary)

    def encode(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Ids (batch, max_len) int64 and padding mask (batch, max_len) bool, True at padding.

        An instruction longer than ``max_len`` words is an error (silently cutting it could drop the
        word that says which object to pick).
        """
        if isinstance(texts, str):
            raise TypeError("encode takes a list of instructions, not one str")
        ids = torch.full((len(texts), self.max_len), PAD_ID, dtype=torch.long)
        for row, text in enumerate(texts):
            words = split_words(text)
            if len(words) > self.max_len:
                raise ValueError(f"instruction {text!r} has {len(words)} words; this tokenizer takes at most {self.max_len}")
            if not words:
                raise ValueError(f"instruction {text!r} has no words")
            ids[row, :len(words)] = torch.tensor([self.index.get(w, UNK_ID) for w in words])
        return ids, ids == PAD_ID

    def decode(self, ids: torch.Tensor) -> list[str]:
        """Words back from ids (batch, max_len), padding dropped."""
        return [" ".join(self.vocabulary[i] for i in row.tolist() if i != PAD_ID) for row in ids]

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable form (it travels with checkpoints)."""
        return {"words": self.vocabulary[2:], "max_len": self.max_len}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WordTokenizer:
        """Inverse of ``to_dict``."""
        missing = [k for k in ("words", "max_len") if k not in data]
        if missing:
            raise ValueError(f"tokenizer data lack field(s) {missing}")
        return cls(data["words"], max_len=int(data["max_len"]))


class InstructionTable:
    """A pretrained backbone's token ids for a closed set of instructions, as a tokenizer.

    The paper tokenizes instructions with its LM's own tokenizer (Qwen2.5's). The course's
    instructions are a closed set (one per task), so a policy on a Hugging Face backbone stores
    each instruction's ids, computed once by that tokenizer, and needs no tokenizer files at run
    time. ``encode`` has ``WordTokenizer``'s interface: ids right-padded to ``max_len`` with
    ``pad_id`` and the padding mask; an instruction outside the table is an error naming it.
    """

    kind = "table"

    def __init__(self, ids: dict[str, Sequence[int]], pad_id: int, max_len: int) -> None:
        if not ids:
            raise ValueError("the instruction table is empty")
        empty = sorted(text for text, v in ids.items() if len(v) == 0)
        if empty:
            raise ValueError(f"the tokenizer gave no tokens for {empty}")
        longest = max(len(v) for v in ids.values())
        if longest > max_len:
            raise ValueError(f"an instruction has {longest} tokens, more than max_len = {max_len}")
        self.ids = {text: [int(i) for i in v] for text, v in ids.items()}
        self.pad_id, self.max_len = int(pad_id), int(max_len)

    @classmethod
    def from_tokenizer(cls, tokenizer: Any, texts: Iterable[str]) -> InstructionTable:
        """Each text's ids from a Hugging Face tokenizer (no special tokens added)."""
        ids = {text: tokenizer(text, add_special_tokens=False)["input_ids"] for text in sorted(set(texts))}
        pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
        if pad is None:
            raise ValueError("the tokenizer has neither a padding nor an end-of-text token to pad with")
        return cls(ids, pad, max(len(v) for v in ids.values()))

    def encode(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Ids (batch, max_len) int64 and padding mask (batch, max_len) bool, True at padding."""
        if isinstance(texts, str):
            raise TypeError("encode takes a list of instructions, not one str")
        unknown = sorted({t for t in texts if t not in self.ids})
        if unknown:
            raise ValueError(f"instruction(s) {unknown} are not in this policy's table; it knows {sorted(self.ids)}")
        ids = torch.full((len(texts), self.max_len), self.pad_id, dtype=torch.long)
        padding = torch.ones(len(texts), self.max_len, dtype=torch.bool)
        for row, text in enumerate(texts):
            n = len(self.ids[text])
            ids[row, :n], padding[row, :n] = torch.tensor(self.ids[text]), False
        return ids, padding

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable form (it travels with checkpoints)."""
        return {"kind": self.kind, "ids": self.ids, "pad_id": self.pad_id, "max_len": self.max_len}


def instruction_tokenizer_from_dict(data: dict[str, Any]) -> WordTokenizer | InstructionTable:
    """The tokenizer a checkpoint stored: an ``InstructionTable`` (``kind`` "table") or a ``WordTokenizer``."""
    if data.get("kind") == InstructionTable.kind:
        return InstructionTable(data["ids"], data["pad_id"], data["max_len"])
    return WordTokenizer.from_dict(data)
