"""Effect plan rules (issue 10): each decision has a reason; flags override and say so."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError, SettingsError
from pipeline.model import Material, Plant
from pipeline.plan.effects import SceneProfile, format_plan, load_scene_profile, make_plan


def _card_plant(transmittance=(0.04, 0.14, 0.02), double_sided=True, size=1.0):
    leaf = Material("leaf", role="leaf", double_sided=double_sided,
                    transmittance=np.array(transmittance, np.float32))
    pos = np.array([[0, 0, 0], [size, 0, 0], [size, size, 0], [0, size, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    return Plant("card", pos, faces, np.zeros((2, 3, 2), np.float32), np.zeros(2, np.int32), [leaf])


def test_no_translucent_material_turns_translucency_off_with_reason():
    plan = make_plan(_card_plant(transmittance=(0, 0, 0), double_sided=False))
    assert not plan.translucency
    assert "no material transmits light" in plan.reasons["translucency"]
    assert "translucency" not in plan.effects()
    assert not plan.two_sided


def test_translucent_leaves_get_three_bands_even_in_draft():
    plan = make_plan(_card_plant(), quality="draft")
    assert plan.translucency and plan.bands == 3
    assert "band 2" in plan.reasons["bands"]
    opaque = make_plan(_card_plant(transmittance=(0, 0, 0)), quality="draft")
    assert opaque.bands == 2


def test_overcast_only_profile_has_no_sun_pass():
    plan = make_plan(_card_plant(), SceneProfile(weather=("overcast",)))
    assert plan.sun == "none"
    assert "overcast only" in plan.reasons["sun"]
    assert make_plan(_card_plant()).sun == "shadow_map"


def test_forced_flag_overrides_and_says_so():
    plan = make_plan(_card_plant(), force={"translucency": False, "bands": 5, "bounces": 0})
    assert not plan.translucency and plan.bands == 5 and not plan.interreflection
    assert "forced" in plan.reasons["translucency"]
    assert set(plan.forced) == {"translucency", "bands", "interreflection"}
    assert "(forced)" in format_plan(plan)


def test_close_views_recommend_per_texel_transfer():
    far = make_plan(_card_plant(size=1.0), SceneProfile(min_distance=50.0))
    near = make_plan(_card_plant(size=1.0), SceneProfile(min_distance=0.3))
    assert not far.per_texel and not near.per_texel  # only the preset or a flag turns it on
    assert "closer than" in near.reasons["per_texel"]
    assert "closer than" not in far.reasons["per_texel"]
    assert make_plan(_card_plant(size=1.0), quality="high").per_texel


def test_default_spreads_a_vertex_rays_over_four_covered_points():
    from pipeline.transfer.stage import TransferSettings

    plan = make_plan(_card_plant())
    assert (plan.covered_density, plan.samples) == (4, 128)  # 512 rays a leaf vertex, as 1 x 512 was
    assert "4 covered points" in plan.reasons["covered_density"] and "512 rays" in plan.reasons["covered_density"]
    ts = TransferSettings.from_plan(plan)
    assert (ts.covered_density, ts.samples) == (4, 128)
    assert make_plan(_card_plant(), quality="draft").covered_density == 1
    forced = make_plan(_card_plant(), force={"covered_density": 1})
    assert forced.covered_density == 1 and "covered_density" in forced.forced
    assert TransferSettings.from_plan(forced).covered_density == 1


@pytest.mark.parametrize("force", [{"bands": 0}, {"bands": 99}, {"samples": -3}, {"warp": 1},
                                   {"sun": "moon"}, {"covered_density": 0}, {"covered_density": 17}])
def test_absurd_forces_are_rejected(force):
    with pytest.raises(SettingsError):
        make_plan(_card_plant(), force=force)


def test_scene_profile_toml(tmp_path):
    p = tmp_path / "overcast.toml"
    p.write_text('name = "grey"\n[lighting]\nweather = ["overcast"]\ntimes = ["09:00", "17:00"]\n'
                 '[viewing]\nmin_distance = 20\n')
    prof = load_scene_profile(p)
    assert prof.name == "grey" and prof.weather == ("overcast",) and not prof.has_sun
    bad = tmp_path / "bad.toml"
    bad.write_text('[lighting]\nweather = ["foggy"]\n')
    with pytest.raises(InputError, match="foggy"):
        load_scene_profile(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[lighting\n")
    with pytest.raises(InputError, match="broken.toml"):
        load_scene_profile(broken)
