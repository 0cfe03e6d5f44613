"""One rule for settings <-> dict: a round trip, and one typed error naming the field."""

import pytest

from irmap_gui.core.settings import CORRECTIONS, MAPPINGS, MapperSettings, SettingsError
from irmap_gui.core.spec import MountPose


def test_round_trip_keeps_every_field():
    s = MapperSettings(alpha=0.2, mapping="inverse", correction="raw", origin_cm=(1.0, -2.0),
                       mount=MountPose(x_cm=3.0, y_cm=0.0, theta_rad=0.1)).validate()
    assert MapperSettings.from_dict(s.to_dict()) == s
    # missing fields take the defaults, except the Bayesian map's upper bound and deskew:
    # settings saved before they existed keep the map they were mapped with
    assert MapperSettings.from_dict({}) == MapperSettings(bayes_clamp_high=None, deskew=False)


@pytest.mark.parametrize("d, field", [
    ({"alpha": 1.5}, "alpha"),
    ({"mapping": "nope"}, "mapping"),
    ({"correction": "nope"}, "correction"),
    ({"colour": "red"}, "colour"),
    ({"origin_cm": 3}, "origin_cm"),
    ({"mount": 3}, "mount"),
    ({"mount": {"height": 1}}, "mount"),
    ({"mount": {"x_cm": "a"}}, "mount"),
    ({"cell_cm": "5"}, "cell_cm"),
    ({"clamp_logodds": [1, 2]}, "clamp_logodds"),
])
def test_a_bad_field_is_named(d, field):
    with pytest.raises(SettingsError) as info:
        MapperSettings.from_dict(d)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_not_an_object():
    with pytest.raises(SettingsError) as info:
        MapperSettings.from_dict([1, 2])
    assert info.value.field is None


def test_every_name_is_accepted():
    for m in MAPPINGS:
        for c in CORRECTIONS:
            MapperSettings(mapping=m, correction=c).validate()
