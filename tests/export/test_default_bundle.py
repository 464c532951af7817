"""``python -m export.default_bundle`` is what lm-run calls for its built-in model."""

from export.default_bundle import main


def test_it_takes_exactly_one_output_directory(capsys):
    assert main([]) == 2 and "usage: python -m export.default_bundle OUT_DIR" in capsys.readouterr().err
