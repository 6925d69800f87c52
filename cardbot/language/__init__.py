"""Instruction text -> tokens -> ids: the tokeniser, number words and the vocabulary."""

from .tokenizer import Token, referenced_numbers, tokenize, token_texts
from .vocab import Vocabulary

__all__ = ["Token", "referenced_numbers", "tokenize", "token_texts", "Vocabulary"]
