"""The argument checks every public function, env kwarg, config and command line shares.

Each check takes the argument's name and value, returns the value in its canonical type and raises
``TypeError`` (wrong kind of value) or ``ValueError`` (right kind, wrong value) with a message that
names the argument. Nothing is coerced through truthiness or ``int()``: ``True`` is not the integer 1,
``"no"`` is not a bool, ``2.0`` and ``"3"`` are not integers, a complex number is not a float.
:func:`cli_type` turns a check into an argparse ``type=`` so that scripts word their errors the same way.

This module is a leaf: it imports nothing from the package.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Collection, Mapping
from typing import Any

import numpy as np

__all__ = ["check_array", "check_bool", "check_choice", "check_float", "check_int", "check_labels", "check_mapping",
           "check_non_negative_int", "check_positive_int", "check_seed", "cli_type"]


def _is_integer(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _range_text(low: Any, high: Any, low_open: bool = False, high_open: bool = False) -> str:
    if low is not None and high is not None:
        return f" in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f" {'>' if low_open else '>='} {low}"
    if high is not None:
        return f" {'<' if high_open else '<='} {high}"
    return ""


def check_int(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an ``int`` in ``[low, high]`` (either bound optional); bools, floats and strings are refused."""
    if not _is_integer(value):
        raise TypeError(f"{name} must be an integer{_range_text(low, high)}, got {value!r} ({type(value).__name__})")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{name} must be an integer{_range_text(low, high)}, got {value!r}")
    return int(value)


def check_positive_int(name: str, value: Any) -> int:
    """``value`` as an ``int >= 1``."""
    return check_int(name, value, low=1)


def check_non_negative_int(name: str, value: Any) -> int:
    """``value`` as an ``int >= 0``."""
    return check_int(name, value, low=0)


def check_bool(name: str, value: Any, allow_none: bool = False) -> bool | None:
    """``value`` as a ``bool`` (Python or NumPy); ``"no"``, ``"False"``, ``0``, ``1`` and NaN are refused."""
    if value is None and allow_none:
        return None
    if not isinstance(value, (bool, np.bool_)):
        none = " or None" if allow_none else ""
        raise TypeError(f"{name} must be True or False{none}, got {value!r} ({type(value).__name__})")
    return bool(value)


def check_float(name: str, value: Any, low: float | None = None, high: float | None = None, *,
                low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as a finite ``float`` in the range (bounds optional, closed unless ``*_open``); ints are accepted."""
    requirement = f"{name} must be a finite number{_range_text(low, high, low_open, high_open)}"
    if not _is_real(value):
        raise TypeError(f"{requirement}, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not np.isfinite(number) or (low is not None and (number <= low if low_open else number < low)) \
            or (high is not None and (number >= high if high_open else number > high)):
        raise ValueError(f"{requirement}, got {value!r}")
    return number


def check_choice(name: str, value: Any, valid: Collection[str]) -> str:
    """``value`` when it is one of the strings ``valid``, else ``ValueError`` listing them."""
    if not isinstance(value, str) or value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid: {sorted(valid)}")
    return value


def check_mapping(name: str, value: Any, allow_none: bool = True) -> dict[str, Any]:
    """``value`` as a new ``dict`` (``None`` gives ``{}`` when allowed); keys must be strings."""
    if value is None and allow_none:
        return {}
    if not isinstance(value, Mapping):
        raise TypeError(f"{name} must be a mapping (a dict of option names to values), got {value!r} "
                        f"({type(value).__name__})")
    bad = [key for key in value if not isinstance(key, str)]
    if bad:
        raise TypeError(f"{name} keys must be strings, got {bad!r}")
    return dict(value)


def check_array(name: str, value: Any, shape: tuple[int, ...] | None = None, finite: bool = True) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (None: any), finite unless ``finite=False``.

    Only real numbers are accepted: bools, complex numbers, strings, ``None`` and other objects raise
    ``TypeError`` naming ``name`` (NumPy would turn ``True`` into 1.0, ``"0.5"`` into 0.5, drop an
    imaginary part with only a warning, and turn ``None`` into NaN).
    """
    try:
        arr = np.asarray(value)
    except ValueError as err:  # ragged nesting
        raise ValueError(f"{name} must be a rectangular array of numbers, got {value!r} ({err})") from None
    if arr.dtype.kind not in "iuf":
        if arr.dtype.kind == "O" and any(item is None for item in arr.flat):
            raise TypeError(f"{name} must hold numbers; it holds None: {value!r}")
        kinds = {"b": "bools", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects",
                 "M": "dates", "m": "time deltas", "V": "raw data"}
        raise TypeError(f"{name} must hold real numbers, got {kinds.get(arr.dtype.kind, arr.dtype)}: {value!r}")
    arr = arr.astype(float, copy=False)
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if finite and not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got NaN or infinite values: {value!r}")
    return arr


def check_labels(name: str, value: Any, count: int | None = None, count_name: str | None = None) -> tuple[str, ...]:
    """``value`` as a tuple of distinct, non-empty strings (names of outcomes, columns, ...), ``count`` of them
    when given (``count_name`` says what fixes the count, e.g. ``"n_outcomes"``).

    A string, a mapping or a set is not a sequence of labels; labels that are not strings (``(0, 1)``) raise
    ``TypeError`` (``str()`` would turn them into names silently); empty or repeated labels, or a wrong count,
    ``ValueError``.
    """
    wanted = f"{count_name} = {count} " if count_name else (f"{count} " if count is not None else "")
    requirement = f"{name} must be a sequence of {wanted}distinct non-empty strings (one name per outcome)"
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, (tuple, list)):
        raise TypeError(f"{requirement}, got {value!r} ({type(value).__name__})")
    not_strings = [label for label in value if not isinstance(label, str)]
    if not_strings:
        raise TypeError(f"{requirement}, got {tuple(value)!r}: {not_strings[0]!r} is not a string (it is of type "
                        f"{type(not_strings[0]).__name__})")
    if count is not None and len(value) != count:
        raise ValueError(f"{requirement}, got {len(value)}: {tuple(value)!r}")
    if any(not label.strip() for label in value):
        raise ValueError(f"{requirement}, got an empty label: {tuple(value)!r}")
    repeated = sorted({label for label in value if value.count(label) > 1})
    if repeated:
        raise ValueError(f"{requirement}, got {repeated} more than once: {tuple(value)!r}")
    return tuple(str(label) for label in value)


def check_seed(name: str, value: Any) -> int | None:
    """A generator seed: ``None`` (fresh entropy) or an integer >= 0."""
    return None if value is None else check_non_negative_int(name, value)


def cli_type(check: Callable[..., Any], parse: Callable[[str], Any] = int, *args: Any,
             **kwargs: Any) -> Callable[[str], Any]:
    """An argparse ``type=`` that parses the text with ``parse`` (``int`` or ``float``), then applies ``check``.

    ``cli_type(check_positive_int)`` makes ``--repetitions 0`` exit with ``argument --repetitions: must be
    an integer >= 1, got 0`` (argparse adds the flag); extra ``args``/``kwargs`` go to ``check``.
    """
    def parse_and_check(text: str) -> Any:
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {'an integer' if parse is int else 'a number'}, "
                                             f"got {text!r}") from None
        try:
            return check("", value, *args, **kwargs)
        except (TypeError, ValueError) as err:
            raise argparse.ArgumentTypeError(str(err).strip()) from None

    parse_and_check.__name__ = check.__name__.removeprefix("check_")
    return parse_and_check
