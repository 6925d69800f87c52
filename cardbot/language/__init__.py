"""Instruction text -> tokens -> ids: the tokeniser, number words and the vocabulary."""

from .tokenizer import Token, tokenize, token_texts
from .vocab import Vocabulary

__all__ = ["Token", "tokenize", "token_texts", "Vocabulary"]
