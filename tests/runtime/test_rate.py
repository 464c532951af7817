from runtime.rate import RateKeeper


class FakeClock:
    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.now += seconds


def test_keep_time_sleeps_to_absolute_deadlines_so_lateness_does_not_pile_up():
    clock = FakeClock()
    rate = RateKeeper(5.0, clock=clock, sleep=clock.sleep)
    clock.now += 0.05  # a 50 ms step
    assert rate.keep_time() is False
    assert abs(clock.sleeps[-1] - 0.15) < 1e-9
    clock.now += 0.25  # a late step: no sleep, and the next deadline stays on the grid
    assert rate.keep_time() is True
    clock.now += 0.05
    rate.keep_time()
    assert abs(clock.now - 100.6) < 1e-9


def test_lagging_when_the_average_period_is_long():
    clock = FakeClock()
    rate = RateKeeper(10.0, clock=clock, sleep=clock.sleep)
    for _ in range(30):
        clock.now += 0.2
        rate.keep_time()
    assert rate.lagging


def test_sections_time_the_parts_of_a_step():
    clock = FakeClock()
    rate = RateKeeper(5.0, clock=clock, sleep=clock.sleep)
    rate.start_step()
    with rate.section("infer"):
        clock.now += 0.07
    assert abs(rate.sections["infer"] - 0.07) < 1e-9
