"""User-facing errors: one clear message naming the field and the value, never a traceback."""


class SimUserError(Exception):
    """Bad user input (scenario YAML, CLI value). ``str(err)`` is the whole message."""


def bad_value(field: str, value: object, why: str) -> SimUserError:
    """Build the standard message ``<field> = <value!r>: <why>``."""
    return SimUserError(f"{field} = {value!r}: {why}")
