"""The structured scene families: deterministic, valid, clear of the base, with the parts their
names promise, and mixed into dataset generation as the config says."""
import json
from collections import Counter

import numpy as np
import pytest

from armfilter.data.generation import MANIFEST, GenerationConfig, generate
from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.scenes.families import FAMILIES, family_of_shard, family_scene, parse_mix
from armfilter.scenes.geometry import boxes_overlap
from armfilter.scenes.scene import BASE_KEEP_OUT, Scene


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "paper"])
def test_families_are_deterministic_clear_of_the_base_and_structured(family, panda):
    lo, hi = (np.array(v) for v in BASE_KEEP_OUT)
    counts = []
    for seed in range(30):
        scene = family_scene(family, seed)
        assert scene == family_scene(family, seed) and scene != family_scene(family, seed + 1)
        names = [o.name for o in scene.obstacles]
        counts.append(len(names))
        expected = {"shelf": ("shelf_back", "shelf_left", "shelf_right", "shelf_board0", "shelf_board1"),
                    "table": ("table_top", "table_leg0", "table_leg3"),
                    "bin": ("bin_bottom", "bin_wall0", "bin_wall3")}[family]
        assert set(expected) <= set(names)
        for o in scene.obstacles:
            assert not boxes_overlap(np.array(o.position), o.rotation(), o.half_extents(), (lo + hi) / 2, np.eye(3),
                                     (hi - lo) / 2), (family, seed, o.name)
            assert np.hypot(*o.position[:2]) < 1.6 and 0 <= o.position[2] < 2.0
        assert Scene.from_dict(scene.to_dict()) == scene  # a valid scene file
    assert len(set(counts)) > 1  # clutter varies
    # The robot can move there: a fair share of uniform states is free, some collide.
    with ExactChecker(panda, family_scene(family, 0)) as checker:
        free = checker.is_valid(panda.sample(400, 0)).mean()
    assert 0.1 < free < 0.95


def test_scene_mix_is_parsed_checked_and_followed():
    assert parse_mix("paper=2,shelf=1,table=1") == (("paper", 0.5), ("shelf", 0.25), ("table", 0.25))
    for bad, message in (("paper=0", "must be positive"), ("cone=1", "is not one of"), ("shelf=x", "not a number"),
                         ("shelf,shelf", "twice")):
        with pytest.raises(ArmfilterError, match=message):
            parse_mix(bad)
    mix = parse_mix("paper=0.5,shelf=0.3,bin=0.2")
    drawn = Counter(family_of_shard(mix, 0, k) for k in range(3000))
    assert abs(drawn["paper"] / 3000 - 0.5) < 0.04 and abs(drawn["bin"] / 3000 - 0.2) < 0.04


def test_generation_records_the_mix_and_each_shards_family(tmp_path):
    config = GenerationConfig("panda", envs=6, states=16, scenes=parse_mix("paper=1,shelf=1,table=1"))
    generate(config, tmp_path, progress=False)
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["config"]["scenes"] == [["paper", 1 / 3], ["shelf", 1 / 3], ["table", 1 / 3]]
    families = [manifest["shards"][str(k)]["scene_family"] for k in range(6)]
    assert families == [family_of_shard(config.scenes, 0, k) for k in range(6)]
    # The default mix describes itself as before scene families existed: old datasets still match.
    assert "scenes" not in GenerationConfig("panda", 4, 8).describe()
    assert GenerationConfig("panda", 4, 8).digest != config.digest
