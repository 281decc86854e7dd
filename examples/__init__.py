"""Examples of bringing your own road, controller or car to the testbed, and the measurements behind the README."""

from __future__ import annotations

from collections.abc import Callable


def command_line(main: Callable[[], None]) -> None:
    """An example's command line: ``main()``, a missing or bad file answered with its message, not a traceback."""
    try:
        main()
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"error: {e}") from None
