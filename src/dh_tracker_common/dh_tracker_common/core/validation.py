"""Range checks for configuration values, with errors that name the parameter."""

from __future__ import annotations

import math

__all__ = ["ConfigError", "check_int_range", "check_range"]


class ConfigError(ValueError):
    """A configuration value is outside its allowed range or of the wrong type."""


def _describe(low: float, high: float, low_open: bool, high_open: bool) -> str:
    left = "(" if low_open else "["
    right = ")" if high_open else "]"
    return f"{left}{low:g}, {high:g}{right}"


def check_range(
    name: str,
    value: float,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``float(value)`` if it lies in the interval, else raise :class:`ConfigError`.

    Args:
        name: Parameter name as the user knows it (e.g. ``"scan_radius_nm"``).
        value: The value to check.
        low, high: Interval bounds.
        low_open, high_open: Whether the bound itself is excluded.

    Raises:
        ConfigError: naming the parameter, its value and the allowed interval.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {value!r} is not a number; expected a value in "
                          f"{_describe(low, high, low_open, high_open)}") from None
    too_low = number <= low if low_open else number < low
    too_high = number >= high if high_open else number > high
    if math.isnan(number) or too_low or too_high:
        raise ConfigError(
            f"{name} = {value!r} is out of range; expected a value in "
            f"{_describe(low, high, low_open, high_open)}"
        )
    return number


def check_int_range(name: str, value: int, low: int, high: int) -> int:
    """Return ``value`` as an int if it is an integer in ``[low, high]``.

    Raises:
        ConfigError: if ``value`` is not integral or is outside ``[low, high]``.
    """
    if isinstance(value, bool) or not float(value).is_integer():
        raise ConfigError(f"{name} = {value!r} is not an integer; expected an integer in "
                          f"[{low}, {high}]")
    number = int(value)
    if not low <= number <= high:
        raise ConfigError(f"{name} = {value!r} is out of range; expected an integer in "
                          f"[{low}, {high}]")
    return number
