"""Errors a user can act on. The CLI prints these as one line and exits with status 2 (bad input),
3 (unstable) or 74 (output could not be written)."""


class ConfigError(ValueError):
    """Bad input: names the field, the value and the rule it breaks."""

    def __init__(self, field: str, value, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {_short(value)}: {rule}")


class InstabilityError(RuntimeError):
    """The run went unstable; names the step, the particle ids and the reason."""

    def __init__(self, step: int, ids, reason: str):
        self.step, self.ids, self.reason = int(step), [int(i) for i in list(ids)[:10]], reason
        more = "" if len(list(ids)) <= 10 else f" (+{len(list(ids)) - 10} more)"
        super().__init__(f"unstable at step {self.step}: {reason}; particle ids {self.ids}{more}")


class OutputError(RuntimeError):
    """A snapshot or checkpoint could not be written (full disk, quota, permissions): names the file
    and the cause. Files written before it are intact, since every write is atomic."""

    def __init__(self, path, cause: BaseException):
        self.path, self.cause = str(path), cause
        why = " ".join(str(cause).split())          # (HDF5's messages span lines: the report is one)
        super().__init__(f"snapshot writer failed: cannot write {path}: {type(cause).__name__}: {why}")


class CapacityError(RuntimeError):
    """A fixed-capacity buffer would overflow and cannot grow (never a silent truncation)."""


def _short(value) -> str:
    text = repr(value)
    if isinstance(value, str) and len(text) <= 400:     # a name or a file path: whole
        return text
    return text if len(text) <= 80 else text[:77] + "..."
