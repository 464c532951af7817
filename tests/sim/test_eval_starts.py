"""Which starts ``lm-eval --episodes N`` runs: a small subset must not be biased to one heading."""

from collections import Counter

from sim.world import load_world, spread


def grid_starts():
    world = load_world("map2")
    return world.starts((0.0, 0.0, 0.0), "test")


def test_seven_starts_cover_every_heading_and_angle():
    picked = spread(grid_starts(), 7)
    assert len(picked) == 7
    assert len({s.heading_deg for s in picked}) == 7
    assert len({s.approach_deg for s in picked}) == 7
    assert {s.radius_m for s in picked} == {0.5, 1.0}


def test_fourteen_and_twenty_eight_starts_use_each_heading_equally():
    for count in (14, 28):
        picked = spread(grid_starts(), count)
        assert len(set(map(id, picked))) == count
        assert set(Counter(s.heading_deg for s in picked).values()) == {count // 7}
        assert set(Counter(s.approach_deg for s in picked).values()) == {count // 7}
        assert set(Counter(s.radius_m for s in picked).values()) == {count // 2}


def test_all_starts_when_no_count_or_more_than_the_grid():
    starts = grid_starts()
    assert spread(starts, None) == starts
    assert spread(starts, 500) == starts


def test_picks_come_back_in_grid_order():
    starts = grid_starts()
    picked = spread(starts, 10)
    assert [starts.index(s) for s in picked] == sorted(starts.index(s) for s in picked)
