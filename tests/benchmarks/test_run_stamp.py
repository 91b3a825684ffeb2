"""benchmarks.run stamps each section under its title with when and on what it was measured."""

import re

import mujoco
from benchmarks.run import stamped


def test_a_section_is_stamped_under_its_title_and_keeps_its_body() -> None:
    out = stamped("## A section\n\nfirst line\n\n| a | b |\n")
    title, blank, stamp, *body = out.splitlines()
    assert (title, blank) == ("## A section", "")
    assert re.fullmatch(
        r"\*Measured \d{4}-\d\d-\d\d \d\d:\d\d UTC; code nesytamp \S+; "
        rf"MuJoCo {re.escape(mujoco.__version__)}, torch \S+\.\*",
        stamp,
    )
    assert body == ["", "first line", "", "| a | b |"]
