"""A driver URL's settings, read one way by every backend: numbers in a range, durations with
or without units, flags; each refusal names the URL (or file) and the key."""

from __future__ import annotations

from hilmesh.errors import ConfigError


def flag_setting(url: str, key: str, raw: object) -> bool:
    """true/false, 1/0, yes/no, on/off (URL text or a TOML boolean)."""
    if isinstance(raw, bool):
        return raw
    text = str(raw).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ConfigError(url, f"must be true or false, got {raw!r}", key)


def number_setting(url: str, key: str, raw: object, lo: float, hi: float) -> float:
    try:
        value = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(url, f"not a number: {raw!r}", key) from None
    if not lo <= value <= hi:
        raise ConfigError(url, f"must be in [{lo:g}, {hi:g}], got {value:g}", key)
    return value


def seconds_setting(url: str, key: str, raw: object, lo: float, hi: float) -> float:
    """Plain seconds, or a duration with units ("10 ms") as profiles write them."""
    if isinstance(raw, str):
        try:
            raw = float(raw)
        except ValueError:
            from hilmesh.similitude.units import to_si

            try:
                raw = to_si(raw, "s")
            except Exception as exc:
                raise ConfigError(url, f"not a duration: {exc}", key) from None
    return number_setting(url, key, raw, lo, hi)
