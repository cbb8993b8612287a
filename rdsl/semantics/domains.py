"""Finite domains and their value encodings.

Every value of a domain has an index in 0..size-1, so states are integers and
never Python objects. Sequences are mixed-radix numbers, grouped by length.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, cast

from rdsl.errors import RdslUserError

MAX_ENUM_VALUES = 10_000
MAX_DOMAIN_SIZE = 10**12


class DomainError(ValueError, RdslUserError):
    pass


def _contains_by_index(domain, value: Any) -> bool:
    """Membership of domains whose `index` is the check (ranges, sequences)."""
    try:
        domain.index(value)
        return True
    except DomainError:
        return False


@dataclass(frozen=True)
class EnumDomain:
    name: str
    values: tuple[str, ...]

    kind = "enum"

    @property
    def size(self) -> int:
        return len(self.values)

    def index(self, value: Any) -> int:
        try:
            return self._lookup[value]
        except (KeyError, TypeError):
            raise DomainError(f"{value!r} is not a value of {self.name}") from None

    def value(self, index: int) -> str:
        return self.values[index]

    def contains(self, value: Any) -> bool:
        return isinstance(value, str) and value in self._lookup

    @property
    def _lookup(self) -> dict[str, int]:
        cache = self.__dict__.get("_cache")
        if cache is None:
            cache = {v: i for i, v in enumerate(self.values)}
            object.__setattr__(self, "_cache", cache)
        return cache

    def to_json(self) -> dict:
        return {"kind": "enum", "name": self.name, "values": list(self.values)}

    def __eq__(self, other):  # the lookup cache is not part of the value
        return isinstance(other, EnumDomain) and (self.name, self.values) == (other.name, other.values)

    def __hash__(self):
        return hash((self.name, self.values))


@dataclass(frozen=True)
class RangeDomain:
    """low, low+step, …, high. Integer ranges stay ints; decimal ones are rounded to the step's digits."""

    name: str
    low: int | float
    high: int | float
    step: int | float = 1

    kind = "range"

    @property
    def size(self) -> int:
        return int(round((self.high - self.low) / self.step)) + 1  # noqa: RUF046 (numpy numbers may come in)

    @property
    def _digits(self) -> int:
        text = repr(float(self.step)) if isinstance(self.step, float) else "0"
        return len(text.split(".")[1]) if "." in text else 0

    def value(self, index: int) -> int | float:
        if not 0 <= index < self.size:
            raise DomainError(f"index {index} outside {self.name}")
        v = self.low + index * self.step
        return round(v, self._digits) if isinstance(v, float) else v

    def index(self, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DomainError(f"{value!r} is not a number of {self.name}")
        try:
            k = (value - self.low) / self.step
            i = int(round(k))  # noqa: RUF046 (numpy numbers may come in)
        except (OverflowError, ValueError):  # beyond a float, or not a number (nan)
            raise DomainError(f"{value!r} is not a value of {self.name} ({self.describe()})") from None
        if abs(k - i) > 1e-9 or not 0 <= i < self.size:
            raise DomainError(f"{value!r} is not a value of {self.name} ({self.describe()})")
        return i

    def snap(self, value: float) -> int:
        """The index of the nearest value, clamped: how a continuous quantity enters the state."""
        i = int(round((value - self.low) / self.step))  # noqa: RUF046 (numpy numbers may come in)
        return min(max(i, 0), self.size - 1)

    contains = _contains_by_index

    def describe(self) -> str:
        return f"{self.low} .. {self.high} step {self.step}"

    def to_json(self) -> dict:
        return {"kind": "range", "name": self.name, "low": self.low, "high": self.high, "step": self.step}


@dataclass(frozen=True)
class SeqDomain:
    """Sequences over an element domain with min_length ≤ length ≤ max_length."""

    name: str
    element: EnumDomain | RangeDomain
    min_length: int
    max_length: int

    kind = "seq"

    @property
    def size(self) -> int:
        k = self.element.size
        return sum(k**n for n in range(self.min_length, self.max_length + 1))

    def _offset(self, length: int) -> int:
        offsets = self.__dict__.get("_offsets")
        if offsets is None:
            k, acc, offsets = self.element.size, 0, []
            for n in range(self.min_length, self.max_length + 2):
                offsets.append(acc)
                acc += k**n
            object.__setattr__(self, "_offsets", offsets)
        return offsets[length - self.min_length]

    def index(self, value: Any) -> int:
        if not isinstance(value, (tuple, list)):
            raise DomainError(f"{value!r} is not a sequence of {self.name}")
        n = len(value)
        if not self.min_length <= n <= self.max_length:
            raise DomainError(f"a sequence of length {n} is outside {self.name} "
                              f"(length {self.min_length}..{self.max_length})")
        k = self.element.size
        code = 0
        if isinstance(self.element, EnumDomain):
            lookup = self.element._lookup
            try:
                for v in value:
                    code = code * k + lookup[v]
            except (KeyError, TypeError):
                bad = next(v for v in value if not self.element.contains(v))
                raise DomainError(f"{bad!r} is not a value of {self.element.name}") from None
        else:
            for v in value:
                code = code * k + self.element.index(v)
        return self._offset(n) + code

    def __eq__(self, other):  # caches are not part of the value
        return (isinstance(other, SeqDomain) and (self.name, self.element, self.min_length, self.max_length)
                == (other.name, other.element, other.min_length, other.max_length))

    def __hash__(self):
        return hash((self.name, self.element, self.min_length, self.max_length))

    def value(self, index: int) -> tuple:
        if not 0 <= index < self.size:
            raise DomainError(f"index {index} outside {self.name}")
        k = self.element.size
        n = self.min_length
        while index >= k**n:
            index -= k**n
            n += 1
        digits = []
        for _ in range(n):
            index, d = divmod(index, k)
            digits.append(self.element.value(d))
        return tuple(reversed(digits))

    contains = _contains_by_index

    def to_json(self) -> dict:
        return {"kind": "seq", "name": self.name, "element": self.element.to_json(),
                "min_length": self.min_length, "max_length": self.max_length}


Domain = EnumDomain | RangeDomain | SeqDomain


def domain_from_json(d: dict) -> Domain:
    if d["kind"] == "enum":
        return EnumDomain(d["name"], tuple(d["values"]))
    if d["kind"] == "range":
        return RangeDomain(d["name"], d["low"], d["high"], d["step"])
    element = cast(EnumDomain | RangeDomain, domain_from_json(d["element"]))  # the checker refuses a sequence of them
    return SeqDomain(d["name"], element, d["min_length"], d["max_length"])


def iter_values(domain: Domain) -> Iterator[Any]:
    for i in range(domain.size):
        yield domain.value(i)
