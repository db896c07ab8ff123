"""benchmarks/refit_table.py: offline refits paired with a peer fit of the same buffers."""

import json

import pytest

from benchmarks.refit_table import fits, main, table


def refit_row(labels, seed, success, gradient_steps=26000, run="/saved/tight_seed"):
    return dict(run=f"{run}{seed}", labels=labels, seed=seed, success_rate=success, gradient_steps=gradient_steps)


ROWS = [
    *(refit_row("hg_dagger", seed, 0.6, gradient_steps=5000) for seed in range(3)),
    *(refit_row("recap", seed, 0.7 + 0.01 * seed) for seed in range(3)),
    refit_row("outcome", 0, 0.5),
]


def test_each_fit_is_paired_with_the_peer_over_the_seeds_both_have():
    lines = table(fits(ROWS), "hg_dagger@5000").splitlines()
    recap = next(line for line in lines if line.startswith("| recap@26000"))
    assert "0,1,2" in recap and "+0.11 [" in recap and "(3 pairs)" in recap
    outcome = next(line for line in lines if line.startswith("| outcome@26000"))
    assert outcome.endswith("-0.10 (1 pair) |")  # one pair: no interval
    peer = next(line for line in lines if line.startswith("| hg_dagger@5000"))
    assert peer.endswith("| — |")


def test_a_later_row_of_the_same_fit_and_seed_replaces_the_earlier():
    assert fits([*ROWS, refit_row("outcome", 0, 0.9)])["outcome@26000"] == {0: 0.9}


def test_runs_keeps_one_family_of_saved_runs():
    other = refit_row("recap", 7, 0.1, run="/saved/other_seed")
    assert 7 not in fits([*ROWS, other], runs="tight")["recap@26000"]


@pytest.mark.parametrize("peer", ["hg_dagger@26000", "hg_dagger"])
def test_a_peer_not_among_the_fits_is_refused_by_name(tmp_path, capsys, peer):
    path = tmp_path / "rows.jsonl"
    path.write_text("\n".join(json.dumps(row) for row in ROWS))
    with pytest.raises(SystemExit):
        main([str(path), "--peer", peer])
    assert f"the peer fit {peer!r} is not among the rows' fits: hg_dagger@5000, outcome@26000, recap@26000" in (
        capsys.readouterr().err
    )
