"""numba compile options the project shares where it departs from ``njit``'s (pure: no rclpy)."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

_F = TypeVar('_F', bound=Callable[..., Any])


def njit_no_runtime(**options: Any) -> Callable[[_F], _F]:
    """numba's ``njit(**options)`` without its runtime (NRT): the function may allocate
    nothing (an allocation does not compile), and it takes no atomic reference on the arrays
    it binds. (``_nrt`` is numba's private flag, which its stubs do not know; numba is pinned
    in requirements.lock.)"""
    flags: dict[str, Any] = {'_nrt': False, **options}
    return cast(Callable[[_F], _F], njit(**flags))
