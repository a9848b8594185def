"""The report of `clasp eval` on a hand-made sweep whose answers are computed by hand: per-seed means,
means and standard deviations over seeds, seeds with no valid particle, the tie rule, the falls-after-contact
check, the figures, the Markdown and HTML, and bad inputs."""

import csv
import json
from dataclasses import asdict, fields
from html.parser import HTMLParser

import pytest
from matplotlib.image import imread

from clasp_perception.errors import ClaspError
from clasp_perception.experiments.report import write_report
from clasp_perception.experiments.statistics import checks, summarize
from clasp_perception.experiments.sweep import RESULT_COLUMNS as COLUMNS
from clasp_perception.experiments.types import Spread, Verdicts

X = None  # a rejected particle
INF = float("inf")

# (scene, method, seed) -> (events, Chamfer distance in cm of each of 3 particles per observation)
CONTACTS = ["vision", "contact", "contact"]
TRACKS = {
    # shallow_box: CLASP means 5 → 4 → 3 (seed 0) and 7 → 5 → 6 (seed 1): first 6 ± 1, last 4.5 ± 1.5
    ("shallow_box", "clasp", 0): (CONTACTS, [[4, 5, 6], [4, 4, 4], [2, 3, 4]]),
    ("shallow_box", "clasp", 1): (CONTACTS, [[6, 7, 8], [5, 5, 5], [5, 6, 7]]),
    # direct_edit: last 3 and 4 → 3.5 ± 0.5, the best ranked; CLASP 4.5 ≤ 3.5 + max(1.5, 0.5): tied
    ("shallow_box", "direct_edit", 0): (CONTACTS, [[5, 5, 5], [4, 4, 4], [3, 3, 3]]),
    ("shallow_box", "direct_edit", 1): (CONTACTS, [[7, 7, 7], [5, 5, 5], [4, 4, 4]]),
    # rejection: lowest at the last observation (1) but empty in seed 1 there: not ranked
    ("shallow_box", "rejection", 0): (CONTACTS, [[2, 4, X], [1, X, X], [1, X, X]]),
    ("shallow_box", "rejection", 1): (CONTACTS, [[6, 6, 6], [5, X, X], [X, X, X]]),
    # mesh:cup: seed 1 stops after observation 1. CLASP last 5 and 7 → 6 ± 1; rejection 2 and 3 → 2.5 ± 0.5;
    # 6 > 2.5 + 1: CLASP loses
    ("mesh:cup", "clasp", 0): (["vision", "free", "contact"], [[8, 8, 8], [6, 6, 6], [5, 5, 5]]),
    ("mesh:cup", "clasp", 1): (["vision", "free"], [[9, 9, 9], [7, 7, 7]]),
    ("mesh:cup", "rejection", 0): (["vision", "free", "contact"], [[3, 3, 3], [2, 2, 2], [2, 2, 2]]),
    ("mesh:cup", "rejection", 1): (["vision", "free"], [[4, 4, 4], [2, 4, 3]]),
    ("mesh:cup", "ood", 0): (["vision", "free", "contact"], [[9, 9, 9], [9, 9, INF], [X, X, X]]),
    ("mesh:cup", "ood", 1): (["vision", "free"], [[9, 9, 9], [X, X, X]]),
}


def write_results(path, tracks=TRACKS):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for (scene, method, seed), (events, observations) in tracks.items():
            for i, (event, chamfers) in enumerate(zip(events, observations)):
                accepted = [c / 100 for c in chamfers if c is not X]
                likelihood = sum(1 / c for c in accepted) / len(chamfers)
                for p, c in enumerate(chamfers):
                    chamfer = "inf" if c == INF else (0.0 if c is X else c / 100)
                    w.writerow(
                        [scene, seed, method, "pssnet:pssnet_aab", i, event, p, int(c is not X), chamfer, likelihood]
                    )


def job(scene, method, seed, updates, seconds=1.0, status="done", error=None):
    localized = {"torque_tolerance": 0.1} if method == "clasp" else {}  # the others: records from before it
    return {
        **localized,
        "scene": scene,
        "seed": seed,
        "method": method,
        "prior": "pssnet:pssnet_aab",
        "checkpoint": "x.safetensors",
        "particles": 3,
        "status": status,
        "error": error,
        "seconds": seconds,
        "update_seconds": updates,
        "notes": ["bf16 off on CPU"],
    }


def make_sweep(folder):
    write_results(folder / "results.csv")
    jobs = [job(s, m, seed, [0.5]) for s, m, seed in TRACKS if m != "clasp"]
    jobs += [job("shallow_box", "clasp", 0, [1.0, 3.0], 10.0), job("shallow_box", "clasp", 1, [2.0, 10.0], 20.0)]
    jobs += [job("deep_box", "clasp", 0, [], 3.0, "failed", "<bad & 'x'> | pipe")]
    (folder / "jobs.json").write_text(json.dumps(jobs))
    settings = {
        "command": "clasp eval --scenes shallow_box mesh:cup --out sweep",
        "scenes": ["shallow_box", "deep_box", "mesh:cup"],
        "methods": ["clasp", "direct_edit", "rejection", "ood"],
        "seeds": [0, 1],
        "particles": 3,
        "bf16": False,
        "prior_term": "kl",
        "checkpoints": {"shallow_box": "pssnet:pssnet_aab", "mesh:cup": "pssnet:pssnet_aab"},
        "workers": 2,
        "started": "2024-05-01T10:00:00",
        "finished": "2024-05-01T10:30:00",
        "version": "0.1.0",
    }
    (folder / "eval.json").write_text(json.dumps(settings))
    return folder


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    folder = make_sweep(tmp_path_factory.mktemp("sweep"))
    report = write_report(folder)
    return folder, report.read_text(encoding="utf-8")


def test_first_and_last_means_and_stds_over_seeds(sweep):
    s = summarize(sweep[0])
    assert list(s) == ["shallow_box", "mesh:cup"]  # in eval.json's order
    assert list(s["shallow_box"].methods) == ["clasp", "direct_edit", "rejection"]
    clasp = s["shallow_box"].methods["clasp"]
    assert (clasp.first.mean, clasp.first.std) == pytest.approx((6.0, 1.0))
    assert (clasp.last.mean, clasp.last.std) == pytest.approx((4.5, 1.5))
    cup = s["mesh:cup"].methods["clasp"]  # seed 1's last observation is 1, seed 0's is 2
    assert (cup.first.mean, cup.first.std, cup.last.mean, cup.last.std) == pytest.approx((8.5, 0.5, 6.0, 1.0))
    assert s["mesh:cup"].events == {0: "vision", 1: "free", 2: "contact"}
    assert s["shallow_box"].seeds == [0, 1] and s["shallow_box"].prior == "pssnet:pssnet_aab"
    table = sweep[1]
    assert "| shallow_box | clasp | 6.00 ± 1.00 | 4.50 ± 1.50 |" in table
    assert "| mesh:cup | rejection | 3.50 ± 0.50 | 2.50 ± 0.50 |" in table


def test_seeds_without_valid_particle_are_counted_and_left_out(sweep):
    s = summarize(sweep[0])
    rejection = s["shallow_box"].methods["rejection"]
    assert rejection.first == Spread(4.5, 1.5, 0, 2)
    assert rejection.last == Spread(1.0, 0.0, 1, 2)
    assert rejection.accepted_last == {0: (1, 3), 1: (0, 3)}
    assert rejection.first_empty == {0: None, 1: 2}
    assert s["mesh:cup"].methods["ood"].last == Spread(None, None, 2, 2)
    report = sweep[1]
    assert "| shallow_box | rejection | 4.50 ± 1.50 | 1.00 ± 0.00; none (1/2 seeds) |" in report
    assert "| mesh:cup | ood† | 9.00 ± 0.00 | none (2/2 seeds) |" in report  # ood uses the true contact voxels
    assert "| shallow_box | rejection | 1/3, 0/3 | 0, 1 |" in report
    assert "† uses the true contact voxels" in report
    assert (
        "Rejection sampling first has no valid particle at observation 2 in seed 1; it keeps one throughout in seed 0."
        in report
    )


def test_tie_rule_tied_but_not_best_and_losing(sweep):
    c = checks(sweep[0])
    box, cup = c["shallow_box"], c["mesh:cup"]
    assert box["winner"] == "direct_edit"  # rejection's 1.0 is not ranked: seed 1 has no valid particle
    assert (box["winner_mean_cm"], box["clasp_mean_cm"]) == pytest.approx((3.5, 4.5))
    assert box["best_or_tied"] is True
    assert cup["winner"] == "rejection" and cup["best_or_tied"] is False
    report = sweep[1]
    assert "At the last observation direct_edit† has the lowest mean Chamfer distance, 3.50 ± 0.50 cm." in report
    assert "CLASP (4.50 ± 1.50 cm) is tied with the best: 4.50 ≤ 3.50 + 1.50 cm." in report
    assert "CLASP (6.00 ± 1.00 cm) is not tied with the best: 6.00 > 2.50 + 1.00 cm." in report
    assert "Not ranked, having no valid particle in some seeds: rejection (1/2 seeds)." in report


def test_falls_after_each_contact_lists_the_exception(sweep):
    c = checks(sweep[0])
    box = c["shallow_box"]
    assert (box["contacts"], box["falls"], box["falls_after_contacts"]) == (4, 3, False)
    assert box["exceptions"] == ["seed 1, observation 2: 5.00 → 6.00 cm"]
    assert c["mesh:cup"]["falls_after_contacts"] is None  # not a box scene
    report = sweep[1]
    assert "falls after 3 of 4 contacts; exceptions: seed 1, observation 2: 5.00 → 6.00 cm." in report
    assert "| shallow_box | PASS | FAIL (3/4) |" in report
    assert "| mesh:cup | FAIL | n/a |" in report
    assert json.loads((sweep[0] / "checks.json").read_text()) == c


def test_settings_failures_and_wall_times(sweep):
    report = sweep[1]
    assert "```\nclasp eval --scenes shallow_box mesh:cup --out sweep\n```" in report
    assert "| checkpoints | shallow_box: pssnet:pssnet_aab; mesh:cup: pssnet:pssnet_aab |" in report
    assert "| machine | n/a |" in report and "| bf16 | False |" in report
    assert (
        "| contacts' CHS | the paper's (eq. 2): direct_edit, ood, rejection; localized by the joint torques, "
        "tolerance 0.1 (robot.chs): clasp |" in report
    )
    assert "2024-05-01T10:00:00 → 2024-05-01T10:30:00 (30.0 min)" in report
    assert "| deep_box | 0 | clasp | <bad & 'x'> \\| pipe |" in report
    # clasp updates 1, 3, 2, 10 s: median 2.5, max 10; done jobs 10 and 20 s (the failed one is left out)
    assert "| clasp | 2.50 | 10.00 | 15.0 | 4 |" in report
    assert "- bf16 off on CPU (11 jobs)" in report


def test_figures_are_linked_valid_small_pngs(sweep):
    folder, report = sweep
    for scene in ("shallow_box", "mesh_cup"):
        for kind in ("chamfer", "likelihood"):
            path = folder / "figures" / f"{scene}_{kind}.png"
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert 10_000 < path.stat().st_size < 300_000
            image = imread(path)
            assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500
            assert f"](figures/{scene}_{kind}.png)" in report


class _Tables(HTMLParser):
    """The tables of an HTML page, each a list of rows of cell texts."""

    def __init__(self):
        super().__init__()
        self.tables, self.cell = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("th", "td"):
            self.cell = []

    def handle_endtag(self, tag):
        if tag in ("th", "td"):
            self.tables[-1][-1].append("".join(self.cell))
            self.cell = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


def markdown_tables(text):
    """The tables of a Markdown text, each a list of rows of cell texts (the --- row left out)."""
    tables, rows = [], None
    for line in text.splitlines() + [""]:
        if line.startswith("| "):
            rows = [] if rows is None else rows
            if not line.startswith("| --- "):
                rows.append([c.replace("\\|", "|") for c in line[2:-2].split(" | ")])
        elif rows is not None:
            tables.append(rows)
            rows = None
    return tables


def test_html_has_the_same_tables_escaped(sweep):
    page = (sweep[0] / "report.html").read_text(encoding="utf-8")
    assert "<td>&lt;bad &amp; 'x'&gt; | pipe</td>" in page
    assert "<bad" not in page
    parser = _Tables()
    parser.feed(page)
    assert parser.tables == markdown_tables(sweep[1])
    assert len(parser.tables) == 6 and ["shallow_box", "clasp", "6.00 ± 1.00", "4.50 ± 1.50"] in parser.tables[2]
    assert '<img src="figures/mesh_cup_chamfer.png"' in page
    assert "<h2>Checks</h2>" in page and "<h3>mesh:cup</h3>" in page


def test_checks_json_is_the_verdicts_as_dicts(sweep):
    saved = json.loads((sweep[0] / "checks.json").read_text())
    verdicts = {scene: s.verdicts for scene, s in summarize(sweep[0]).items()}
    assert all(isinstance(v, Verdicts) for v in verdicts.values())
    assert saved == {scene: asdict(v) for scene, v in verdicts.items()}
    assert list(saved["shallow_box"]) == [f.name for f in fields(Verdicts)]


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda text: text.replace("chamfer_m,", "chamfer,"), "missing column(s) chamfer_m"),
        (lambda text: text.replace(",0.04,", ",0.0x4,", 1), "column chamfer_m: bad value '0.0x4'"),
        (lambda text: text.replace(",contact,", ",touch,", 1), "event one of vision/free/contact"),
    ],
)
def test_malformed_results_name_the_file(tmp_path, edit, message):
    write_results(tmp_path / "results.csv")
    path = tmp_path / "results.csv"
    path.write_text(edit(path.read_text()))
    with pytest.raises(ClaspError, match="results.csv") as error:
        write_report(tmp_path)
    assert error.value.path == path and message in str(error.value)
    assert not (tmp_path / "report.md").exists()


def test_missing_results_and_bad_json_name_the_file(tmp_path):
    with pytest.raises(ClaspError, match="missing results file") as error:
        summarize(tmp_path)
    assert error.value.path == tmp_path / "results.csv"
    write_results(tmp_path / "results.csv")
    (tmp_path / "jobs.json").write_text("[{")
    with pytest.raises(ClaspError, match="not valid JSON") as error:
        write_report(tmp_path)
    assert error.value.path == tmp_path / "jobs.json"


def test_results_alone_give_a_report_with_settings_not_available(tmp_path):
    write_results(tmp_path / "results.csv", {("deep_box", "clasp", 3): (["vision", "contact"], [[3, 3, 3], [2, 2, 2]])})
    report = write_report(tmp_path).read_text(encoding="utf-8")  # no eval.json, no jobs.json
    assert "```\nn/a\n```" in report and "| seeds | n/a |" in report and "| wall time | n/a → n/a |" in report
    assert "| contacts' CHS | n/a |" in report
    assert "CLASP is best. CLASP's mean Chamfer distance falls after 1 of 1 contacts." in report
    assert "| deep_box | PASS | PASS (1/1) |" in report
    assert "| clasp | n/a | n/a | n/a | 0 |" in report
    assert checks(tmp_path)["deep_box"]["falls_after_contacts"] is True
