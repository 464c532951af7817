"""The run report: what lm-run prints and writes after a run."""


def test_the_run_report_says_how_many_steps_an_int8_bundle_stepped_in_fp32():
    from runtime.loop import EpisodeResult, StepRecord
    from runtime.report import build_report, format_report

    steps = [StepRecord(k, 0.2 * k, {"total": 20.0, "infer": 18.0}, 5.0, (1, 1, 1), None, None, [], [], False)
             for k in range(3)]
    fallback = {"margin": 0.3, "steps": 3, "fallback_steps": 1}
    text = format_report(build_report(EpisodeResult("reached", steps=steps), "int8-bundle", {}, {"fallback": fallback}))
    assert "int8 near ties (margin < 0.3) stepped in fp32: 1 of 3 steps" in text
    assert "stepped in fp32" not in format_report(build_report(EpisodeResult("reached", steps=steps), "fp32", {},
                                                               {"fallback": None}))
