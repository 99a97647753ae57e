"""The shared validation helpers of spacepose.errors."""

import math
from types import SimpleNamespace

import pytest

from spacepose.errors import InputError, check_fields
from spacepose.navigation import FilterConfig
from spacepose.render.scene import Material
from spacepose.vision.edges import EdgeParams
from spacepose.vision.tracking import DetectParams, TrackParams


def test_check_fields_names_the_field_and_the_bound():
    ok = SimpleNamespace(a=0.0, b=2.0)
    check_fields(ok, ("a", "b"), "P")
    with pytest.raises(InputError, match=r"P\.a must be finite and > 0, got 0\.0"):
        check_fields(ok, ("a", "b"), "P", positive=True)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(InputError, match=r"P\.b must be finite and >= 0"):
            check_fields(SimpleNamespace(a=1.0, b=bad), ("a", "b"), "P")


@pytest.mark.parametrize(
    "make, word",
    [
        (lambda: TrackParams(huber_k=-1.0), "TrackParams.huber_k"),
        (
            lambda: DetectParams(anchor_threshold=0.0),
            "DetectParams.anchor_threshold must be finite and > 0",
        ),
        (lambda: DetectParams(stretch_max_gain=math.nan), "DetectParams.stretch_max_gain"),
        (lambda: FilterConfig(gate_sigma=-1.0), "filter.gate_sigma"),
        (lambda: Material(albedo=math.inf), "Material.albedo"),
        (lambda: EdgeParams(straight_rms_px=-0.5), "EdgeParams.straight_rms_px"),
    ],
)
def test_parameter_dataclasses_use_it(make, word):
    with pytest.raises(InputError, match=word):
        make()
