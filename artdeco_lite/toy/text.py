"""Prompts of the toy world and a word-level tokenizer for the toy multi-view prior.

Prompts have the paper's form (a style and a generic category, no structural description, §3.3 "Data"):
``"a {style} {category}"`` for the styles of :mod:`artdeco_lite.toy.styles` and the categories of
:mod:`artdeco_lite.toy.shapes`, and the cross-category prompt ``"a {style} piece of furniture"`` (trained on
chairs + tables; the paper's cross-category prompts, e.g. "a classic furniture piece made of polished wood").

Deliberate departure: MVDream uses a CLIP text encoder over an open vocabulary; the toy prior embeds a
closed vocabulary of words. Synonyms ("wood" / "wooden", "stool" / "chair", "house" / "building") get the
*same* token id as their canonical word, so a prompt written with a synonym conditions the prior exactly
like the canonical prompt (a stand-in for CLIP putting synonyms close together).
"""
from __future__ import annotations

import string
from typing import Sequence

import torch

from .shapes import CATEGORIES
from .styles import STYLES

__all__ = ["CATEGORY_GROUPS", "STYLE_SYNONYMS", "CATEGORY_SYNONYMS", "VOCAB", "make_prompt", "all_prompts",
           "normalize_prompt", "parse_prompt", "prompt_categories", "Tokenizer"]

CATEGORY_GROUPS: dict[str, tuple[str, ...]] = {"furniture": ("chair", "table")}  # cross-category groups
STYLE_SYNONYMS = {"wood": "wooden", "marbled": "marble", "bricks": "brick", "checked": "checkered",
                  "chequered": "checkered", "stripy": "striped", "spotted": "dotted", "polkadot": "dotted",
                  "gold": "golden", "gilded": "golden", "moss": "mossy"}
CATEGORY_SYNONYMS = {"stool": "chair", "seat": "chair", "desk": "table", "creature": "animal",
                     "house": "building", "gateau": "cake"}
_FILLER = {"an": "a"}  # articles share one id
_STRUCTURE = ("a", "piece", "of")  # words that carry no style/category

# Canonical words get ids 1..N in this order (0 = padding); synonyms reuse their canonical word's id.
_CANONICAL = _STRUCTURE + tuple(STYLES) + tuple(CATEGORIES) + tuple(CATEGORY_GROUPS)
_ALIASES = {**STYLE_SYNONYMS, **CATEGORY_SYNONYMS, **_FILLER}
VOCAB: tuple[str, ...] = _CANONICAL + tuple(_ALIASES)  # every word the tokenizer accepts
_PUNCT = str.maketrans("", "", string.punctuation)


def normalize_prompt(prompt: str) -> list[str]:
    """Lower-case, strip punctuation ("polka-dot" -> "polkadot"), split on whitespace."""
    if not isinstance(prompt, str):
        raise ValueError(f"a prompt must be a str; got {type(prompt).__name__}")
    return prompt.lower().translate(_PUNCT).split()


def make_prompt(style: str, category: str) -> str:
    """The canonical prompt of a (style, category or group) pair."""
    if style not in STYLES:
        raise ValueError(f"unknown style {style!r}; known: {', '.join(STYLES)}")
    if category in CATEGORY_GROUPS:
        return f"a {style} piece of {category}"
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; known: {', '.join(CATEGORIES + tuple(CATEGORY_GROUPS))}")
    return f"a {style} {category}"


def all_prompts(include_groups: bool = True) -> list[str]:
    """Every canonical prompt: styles x categories (style-major), then styles x groups (40 + 8 = 48)."""
    out = [make_prompt(s, c) for s in STYLES for c in CATEGORIES]
    if include_groups:
        out += [make_prompt(s, g) for s in STYLES for g in CATEGORY_GROUPS]
    return out


def _unknown_word_error(word: str, prompt: str) -> ValueError:
    return ValueError(f"unknown word {word!r} in prompt {prompt!r}; known vocabulary: {', '.join(VOCAB)}")


def parse_prompt(prompt: str) -> tuple[str, str]:
    """``"a wood stool"`` -> ``("wooden", "chair")``; ``"a golden piece of furniture"`` -> ``("golden", "furniture")``.

    Raises ValueError for unknown words and for prompts without exactly one style and one category/group
    (the null prompt ``""`` has neither).
    """
    styles, cats = [], []
    for w in normalize_prompt(prompt):
        w = _ALIASES.get(w, w)
        if w in STYLES:
            styles.append(w)
        elif w in CATEGORIES or w in CATEGORY_GROUPS:
            cats.append(w)
        elif w not in _STRUCTURE:
            raise _unknown_word_error(w, prompt)
    if len(styles) != 1 or len(cats) != 1:
        raise ValueError(f"prompt {prompt!r} must name exactly one style ({', '.join(STYLES)}) and one category "
                         f"({', '.join(CATEGORIES + tuple(CATEGORY_GROUPS))}); found styles {styles}, "
                         f"categories {cats}")
    return styles[0], cats[0]


def prompt_categories(prompt: str) -> tuple[str, ...]:
    """The shape categories a prompt covers: ``("chair",)``, or ``("chair", "table")`` for furniture."""
    _, c = parse_prompt(prompt)
    return CATEGORY_GROUPS.get(c, (c,))


class Tokenizer:
    """Word-level tokenizer over the fixed vocabulary :data:`VOCAB`.

    Ids: 0 = padding; canonical words 1..``vocab_size - 1``; a synonym maps to its canonical word's id.
    """

    def __init__(self) -> None:
        self.word_to_id = {w: i + 1 for i, w in enumerate(_CANONICAL)}
        for alias, canon in _ALIASES.items():
            self.word_to_id[alias] = self.word_to_id[canon]
        self.vocab_size = len(_CANONICAL) + 1  # embedding table size (including padding 0)

    def tokenize(self, prompt: str) -> list[int]:
        """One prompt -> its list of ids (no padding)."""
        ids = []
        for w in normalize_prompt(prompt):
            if w not in self.word_to_id:
                raise _unknown_word_error(w, prompt)
            ids.append(self.word_to_id[w])
        return ids

    def encode(self, prompts: Sequence[str], max_len: int = 8) -> torch.Tensor:
        """B prompts -> LongTensor (B, max_len), right-padded with 0; ``""`` -> all padding (the null prompt)."""
        if isinstance(prompts, str):
            raise ValueError("encode takes a list of prompts; wrap a single prompt in a list")
        out = torch.zeros(len(prompts), max_len, dtype=torch.long)
        for b, p in enumerate(prompts):
            ids = self.tokenize(p)
            if len(ids) > max_len:
                raise ValueError(f"prompt {p!r} has {len(ids)} words; max_len is {max_len}")
            out[b, :len(ids)] = torch.tensor(ids, dtype=torch.long)
        return out

    def decode(self, ids: torch.Tensor) -> list[str]:
        """(B, L) ids -> canonical prompts (synonyms come back as canonical words)."""
        inv = {i + 1: w for i, w in enumerate(_CANONICAL)}
        return [" ".join(inv[int(i)] for i in row if int(i) != 0) for row in torch.as_tensor(ids).reshape(len(ids), -1)]
