"""drake_stableinv.settings.LoadTyped: keys checked against the fields, lists to tuples, nested
dataclasses, validation left to the dataclass."""

from dataclasses import dataclass, field

import pytest

from drake_stableinv.settings import LoadTyped


@dataclass(frozen=True)
class Inner:
    k: float = 1.0

    def __post_init__(self):
        if not self.k > 0:
            raise ValueError(f"k must be > 0, got {self.k}")


@dataclass(frozen=True)
class Outer:
    poles: tuple = (-1.0, -2.0)
    inner: Inner = field(default_factory=Inner)
    name: str = "x"


def test_loads_defaults_nested_and_tuples():
    assert LoadTyped(Outer, None, name="--gains") == Outer()
    out = LoadTyped(Outer, {"poles": [-3, [-4, -5]], "inner": {"k": 2}}, name="--gains")
    assert out.poles == (-3, (-4, -5)) and out.inner == Inner(2) and out.name == "x"
    hash(out)  # frozen and hashable: lists became tuples


@pytest.mark.parametrize(("data", "needle"), [
    ([1, 2], "--gains: expected a JSON object, got list"),
    ({"pole": 1}, "--gains: unknown keys ['pole']; valid keys: ['poles', 'inner', 'name']"),
    ({"inner": {"kk": 1}}, "--gains: unknown keys ['kk']; valid keys: ['k']"),
    ({"inner": {"k": -1}}, "--gains: k must be > 0, got -1"),
])
def test_errors_name_the_object_and_the_key(data, needle):
    with pytest.raises(ValueError) as err:
        LoadTyped(Outer, data, name="--gains")
    assert str(err.value) == needle
