"""benchmarks/house.py: the house's figures are read from the tree, and the constructor and module bars hold."""

from benchmarks import house
from sb3_recap import RECAP, HGDAgger


def test_the_figures_are_read_and_meet_the_bars(capsys):
    assert house.parameter_count(RECAP) <= 30  # issue 41's lean constructor
    assert house.parameter_count(HGDAgger) < house.parameter_count(RECAP)
    lines = house.module_lines()
    assert lines["sb3_recap/recap/recap.py"] <= 600 and lines["sb3_recap/common/episodic.py"] <= 500
    graph = house.folder_graph()
    assert "common" in graph["recap"] and not graph["recap"] & {"hg_dagger", "sacfd", "zoo"}
    assert not graph.get("common", set()) - {"common"}  # the bottom layer imports nothing above it
    house.main()
    printed = capsys.readouterr().out
    readme = (house.ROOT / "README.md").read_text()
    assert (
        f"| README | {len(readme.splitlines()):,} lines" in printed
        and f"| `RECAP` constructor | {house.parameter_count(RECAP)}" in printed
    )
