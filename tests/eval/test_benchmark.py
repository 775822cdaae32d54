import json

import pytest

from eval.benchmark import BenchConfig, run_benchmark
from eval.cli import main

SMALL = dict(target_samples=400, predictors=("uniform", "cv"), n_bootstrap=50, test_fraction=0.3)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    res = run_benchmark(out, config=BenchConfig(**SMALL), progress=False, log=lambda _: None)
    return out, res


def test_outputs_written(small_run):
    out, res = small_run
    for name in ("results.json", "timings.json", "table.md", "xt_example.png"):
        assert (out / name).is_file(), name
    for pred in ("uniform", "cv"):
        assert (out / f"criticality_{pred}.png").is_file()
        assert (out / f"reliability_{pred}.png").is_file()
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(res))
    for pred in ("uniform", "cv"):
        r = on_disk["predictors"][pred]
        assert set(r) >= {"B", "G", "C", "D", "Bc", "n_samples", "normalisation", "ci"}
        assert r["Bc"] == pytest.approx(r["G"] + r["C"] + r["D"])
        assert r["n_samples"] == on_disk["data"]["n_test"]
    # the uniform forecast scores (M - 1) / M^2 whatever the data
    assert on_disk["predictors"]["uniform"]["B"] == pytest.approx(3 / 16)
    assert on_disk["data"]["n_train"] + on_disk["data"]["n_test"] == on_disk["data"]["n_samples"]
    assert on_disk["data"]["n_samples"] >= 400

    table = (out / "table.md").read_text()
    assert "| B (Brier) |" in table and "paper IRL" in table and "Not comparable" in table
    # paired comparison: the uniform forecast is (M - 1) / M^2 whatever the data
    pair = on_disk["paired"]["uniform - cv"]
    assert set(pair) == {"B", "Bc"}
    assert pair["B"]["diff"] == pytest.approx(3 / 16 - on_disk["predictors"]["cv"]["B"])
    assert pair["B"]["ci"][0] <= pair["B"]["diff"] <= pair["B"]["ci"][1]
    assert "## Paired differences" in table and "| uniform - cv |" in table
    stats = json.loads((out / "stats.json").read_text())
    assert stats["n_cases"] == on_disk["data"]["n_cases"] and "comparison" in stats


def test_report_html_embeds_every_figure(small_run):
    import base64
    from html.parser import HTMLParser

    out, _ = small_run

    class Imgs(HTMLParser):
        def __init__(self):
            super().__init__()
            self.imgs, self.tables = {}, 0

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if tag == "img":
                self.imgs[a["alt"]] = a["src"]
            self.tables += tag == "table"

    parser = Imgs()
    parser.feed((out / "report.html").read_text())
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs >= {"xt_example.png", "stats.png", "criticality_cv.png", "reliability_uniform.png"}
    assert set(parser.imgs) == pngs
    for name, src in parser.imgs.items():
        head, b64 = src.split(",", 1)
        assert head == "data:image/png;base64", name
        assert base64.b64decode(b64) == (out / name).read_bytes(), name
    assert parser.tables == 3  # scores, paired differences, merge statistics


def test_same_seed_same_results(small_run, tmp_path):
    out, _ = small_run
    run_benchmark(tmp_path, config=BenchConfig(**SMALL), progress=False, log=lambda _: None)
    assert (tmp_path / "results.json").read_text() == (out / "results.json").read_text()


def test_bench_on_user_data_via_cli(tmp_path, capsys):
    from merge_env.data.cases import write_cases
    from merge_env.data.synthetic import generate_cases

    data = tmp_path / "cases"
    data.mkdir()
    write_cases(generate_cases(6, seed=5), data / "part-0.parquet")
    rc = main(["bench", "--data", str(data), "--out", str(tmp_path / "o"), "--predictors", "uniform",
               "--bootstrap", "20", "--no-progress"])
    assert rc == 0
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert res["data"]["n_cases"] == 6 and res["data"]["source"] == str(data)
    assert "leans" in capsys.readouterr().out


def test_bench_config_errors():
    with pytest.raises(ValueError, match="test_fraction"):
        BenchConfig(test_fraction=0.0)
    with pytest.raises(ValueError, match="normalisation"):
        BenchConfig(normalisation="none")
    with pytest.raises(ValueError, match="predictors"):
        BenchConfig(predictors=())


def test_bench_rejects_too_little_data(tmp_path):
    from merge_env.data.cases import write_cases
    from merge_env.data.synthetic import generate_cases

    write_cases(generate_cases(1, seed=1), tmp_path / "one.parquet")
    with pytest.raises(ValueError, match="at least 2 cases"):
        run_benchmark(tmp_path / "o", data=tmp_path / "one.parquet", progress=False, log=lambda _: None)
