"""Dictionaries of lifting functions (the first stage of the pipeline)."""

from koopjax.dictionaries.acd import acd_dictionary
from koopjax.dictionaries.base import Dictionary, DictionarySpec, make_dictionary
from koopjax.dictionaries.gripper import gripper_dictionary, gripper_state_names
from koopjax.dictionaries.polynomial import identity_dictionary, polynomial_dictionary
from koopjax.dictionaries.rbf import rbf_dictionary

__all__ = ["Dictionary", "DictionarySpec", "acd_dictionary", "gripper_dictionary",
           "gripper_state_names", "identity_dictionary", "make_dictionary",
           "polynomial_dictionary", "rbf_dictionary"]
