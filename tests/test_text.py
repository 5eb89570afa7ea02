"""Tests of the toy-world prompts and tokenizer (artdeco_lite.toy.text)."""
import pytest
import torch

from artdeco_lite.toy.shapes import CATEGORIES
from artdeco_lite.toy.styles import STYLES
from artdeco_lite.toy.text import VOCAB, Tokenizer, all_prompts, make_prompt, parse_prompt, prompt_categories


def test_all_prompts_cover_styles_categories_and_furniture():
    ps = all_prompts()
    assert len(ps) == len(set(ps)) == len(STYLES) * (len(CATEGORIES) + 1)
    assert "a wooden chair" in ps and "a wooden piece of furniture" in ps
    for p in ps:
        s, c = parse_prompt(p)
        assert make_prompt(s, c) == p


@pytest.mark.parametrize("prompt, expected", [
    ("a wooden chair", ("wooden", "chair")),
    ("A Wood Stool.", ("wooden", "chair")),
    ("a golden piece of furniture", ("golden", "furniture")),
    ("an gold seat", ("golden", "chair")),
    ("a polka-dot house", ("dotted", "building")),
    ("a mossy animal", ("mossy", "animal")),
])
def test_parse_prompt_with_synonyms_and_punctuation(prompt, expected):
    assert parse_prompt(prompt) == expected


def test_prompt_categories():
    assert prompt_categories("a brick piece of furniture") == ("chair", "table")
    assert prompt_categories("a brick cake") == ("cake",)


def test_parse_prompt_errors():
    with pytest.raises(ValueError, match="exactly one style"):
        parse_prompt("")
    with pytest.raises(ValueError, match="exactly one style"):
        parse_prompt("a wooden golden chair")
    with pytest.raises(ValueError, match="unknown word 'velvet'"):
        parse_prompt("a velvet chair")


def test_encode_shapes_padding_and_null_prompt():
    tok = Tokenizer()
    ids = tok.encode(["a wooden chair", "", "a striped piece of furniture"], max_len=8)
    assert ids.shape == (3, 8) and ids.dtype == torch.long
    assert (ids[1] == 0).all()  # "" is the null prompt: all padding
    assert (ids[0, :3] != 0).all() and (ids[0, 3:] == 0).all()
    assert (ids[2, :5] != 0).all() and (ids[2, 5:] == 0).all()
    assert int(ids.max()) < tok.vocab_size
    # distinct canonical prompts get distinct encodings
    enc = tok.encode(all_prompts())
    assert len({tuple(r.tolist()) for r in enc}) == len(all_prompts())


def test_synonyms_share_ids_and_case_punctuation_are_ignored():
    tok = Tokenizer()
    a = tok.encode(["a wooden chair", "A wood stool!", "an wooden seat"])
    assert torch.equal(a[0], a[1]) and torch.equal(a[0], a[2])
    assert tok.decode(a[1:2]) == ["a wooden chair"]


def test_unknown_word_lists_vocabulary():
    with pytest.raises(ValueError, match="unknown word 'velvet'") as e:
        Tokenizer().encode(["a velvet chair"])
    for w in ("wooden", "chair", "furniture"):
        assert w in str(e.value)
    assert set(VOCAB) >= {"wooden", "wood", "house", "stool"}


def test_encode_rejects_long_prompts_and_bare_strings():
    tok = Tokenizer()
    with pytest.raises(ValueError, match="max_len"):
        tok.encode(["a wooden piece of furniture"], max_len=3)
    with pytest.raises(ValueError, match="list"):
        tok.encode("a wooden chair")
