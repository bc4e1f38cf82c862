//! `report` over a synthetic tree with missing and corrupt parts.

use grdc_run::report::{MetricKind, ReportOptions, ScoreSource, TaskId, build_report};
use grdc_run::stats::Bootstrap;

use crate::synth;

fn opts() -> ReportOptions {
    ReportOptions {
        bootstrap: Bootstrap { reps: 300, seed: 0 },
        poi_reps: 100,
        ..ReportOptions::default()
    }
}

#[test]
fn table_groups_and_flags_missing_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    assert_eq!(r.algos, vec!["grdc", "mappo"]);
    let envs: Vec<&str> = r.tasks.iter().map(|t| t.env.as_str()).collect();
    assert_eq!(envs, vec!["pp", "protoss_5_vs_5"]);
    let pp = TaskId { family: "mpe".into(), env: "pp".into() };
    assert_eq!(pp.kind(), MetricKind::MeanStepReward);
    let c = r.cell("mappo", &pp);
    assert_eq!(c.seeds, vec![0, 1]);
    assert_eq!(c.missing, vec![2]);

    let md = r.table_markdown();
    assert!(md.contains("| GRDC | **"), "{md}");
    assert!(md.contains("(2/3)"), "{md}");
    // A single seed's score stands without a spread.
    let one = build_report(&[tmp.path().join("grdc_pp/0")], &opts()).table_markdown();
    let row = one.lines().find(|l| l.starts_with("| GRDC |")).unwrap();
    // Alone in its column it is no "best": not bold.
    assert!(!row.contains('±') && row.contains("| -1.") && !row.contains("**"), "{one}");
    assert!(md.contains("protoss_5_vs_5 (%)"), "{md}");

    let problems = r.problems_markdown();
    assert!(problems.contains("MAPPO on pp: no score for seed(s) 2"), "{problems}");
    // A method never run on a task is said to have no runs there, not missing seeds.
    let dirs = [tmp.path().join("grdc_pp"), tmp.path().join("mappo_protoss_5_vs_5")];
    let split = build_report(&dirs, &opts()).problems_markdown();
    assert!(split.contains("- GRDC on protoss_5_vs_5: no runs (0 of 3 seeds)"), "{split}");
    assert!(split.contains("- MAPPO on pp: no runs (0 of 3 seeds)"), "{split}");
    assert!(!split.contains("no score for seed"), "{split}");
    assert!(problems.contains("status running"), "{problems}");
    // The running run's absolute metric is of an end a crash cut short: not scored.
    assert!(
        problems.contains(
            "mappo_pp/2/eval/absolute.json: of env step 4000, written by an end the run has not \
             completed: not scored"
        ),
        "{problems}"
    );
    // A completed run without its final evaluation is missing it.
    let lone = tempfile::tempdir().unwrap();
    let spec = synth::Spec {
        write_final: false,
        ..synth::Spec::completed("grdc", "pp", "mpe", 0, -1.5, 4)
    };
    synth::write_run(lone.path(), &spec);
    let missing = build_report(&[lone.path().to_path_buf()], &opts()).problems_markdown();
    assert!(missing.contains("final.json: missing"), "{missing}");
    assert!(
        problems.contains("`grdc train --resume "),
        "the command that continues it: {problems}"
    );
    // The corrupt line is named by file and line number.
    assert!(problems.contains("grdc_protoss_5_vs_5/1/metrics.jsonl: line 1:"), "{problems}");

    // GRDC is better everywhere in the synthetic data.
    let g = r.aggregates.iter().find(|a| a.algo == "grdc").unwrap();
    let m = r.aggregates.iter().find(|a| a.algo == "mappo").unwrap();
    assert!(g.iqm.point > m.iqm.point);
    let poi = r.improvement.iter().find(|(x, y, _)| x == "grdc" && y == "mappo").unwrap();
    assert_eq!(poi.2.point, 1.0);

    let tex = r.table_latex();
    assert!(tex.contains("\\textbf{"), "{tex}");
    assert!(tex.contains("protoss\\_5\\_vs\\_5"), "{tex}");
    let csv = r.table_csv();
    assert!(
        csv.lines()
            .any(|l| l.starts_with("mappo,pp,mpe,mean_step_reward,2,3,") && l.ends_with(",2,ours")),
        "{csv}"
    );
}

/// With `--seeds`, runs of other seeds enter nothing and are named; a cell is flagged by the
/// seeds of the set it lacks, not by its count of runs.
#[test]
fn seeds_outside_the_set_are_left_out_and_named() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let r = build_report(
        &[tmp.path().to_path_buf()],
        &ReportOptions { expected_seeds: Some(vec![0, 2]), ..opts() },
    );
    let pp = TaskId { family: "mpe".into(), env: "pp".into() };
    let c = r.cell("mappo", &pp);
    assert_eq!((c.seeds.clone(), c.missing.clone()), (vec![0], vec![2]));
    assert!(r.cell("grdc", &pp).seeds.iter().all(|s| [0, 2].contains(s)));
    assert!(r.table_markdown().contains("(1/2)"), "{}", r.table_markdown());
    let problems = r.problems_markdown();
    assert!(problems.contains("seed 1 is not among --seeds: left out of the report"), "{problems}");
    assert!(!problems.contains("mappo_pp/1/eval"), "the left-out run adds nothing else");
}

#[test]
fn curves_and_outputs_are_written() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let mut o = opts();
    o.paper = true;
    let r = build_report(&[tmp.path().join("grdc_pp"), tmp.path().join("mappo_pp")], &o);
    let pp = &r.tasks[0];
    let curves = r.curves(pp);
    assert_eq!(curves.len(), 2);
    assert_eq!(curves[0].steps, vec![1000, 2000, 3000, 4000]);
    assert_eq!(curves[0].seeds, 3);
    assert!(curves[0].lo.iter().zip(&curves[0].hi).all(|(l, h)| l <= h));
    let md = r.table_markdown();
    assert!(md.contains("| GRDC (paper) | -1.33 (0.06) |"), "{md}");
    assert!(md.contains("published values"), "{md}");
    // The CSV names the paper's rows as the runs name the methods.
    let csv = r.table_csv();
    assert!(csv.contains("\ngrdc,pp,,mean_step_reward,4,,-1.33,0.06,,,paper\n"), "{csv}");
    assert!(csv.contains("\nsrmarl,pp,") && !csv.contains("SR-MARL"), "{csv}");

    let out = tmp.path().join("report");
    let files = r.write_all(&out, true).unwrap();
    for name in
        ["report.md", "table.md", "table.csv", "table.tex", "aggregates.csv", "marl_eval.json"]
    {
        assert!(out.join(name).is_file(), "{name}");
    }
    let png = std::fs::read(out.join("curves/pp.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(out.join("curves/pp.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("env steps") && svg.contains("GRDC (3 seeds)"));
    assert!(files.len() >= 8);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("- pp: `curves/pp.svg`, `curves/pp.png`"), "{md}");

    // Without figures the report names none.
    let bare = tmp.path().join("bare");
    r.write_all(&bare, false).unwrap();
    assert!(!bare.join("curves/pp.png").exists());
    let md = std::fs::read_to_string(bare.join("report.md")).unwrap();
    assert!(!md.contains("curves/pp.png") && md.contains("Not drawn (`--no-plots`)"), "{md}");
}

#[test]
fn marl_eval_export_has_the_expected_shape() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let j = serde_json::to_value(grdc_run::report::marl_eval::export(&r)).unwrap();
    let run = &j["smac"]["protoss_5_vs_5"]["grdc"]["seed_0"];
    assert_eq!(run["step_0"]["step_count"], 1000);
    assert_eq!(run["step_0"]["win_rate"].as_array().unwrap().len(), 1);
    // The final evaluation (same env step as the last periodic one) carries 32 episodes.
    assert_eq!(run["step_3"]["step_count"], 4000);
    assert_eq!(run["step_3"]["win_rate"].as_array().unwrap().len(), 32);
    assert_eq!(run["absolute_metrics"]["win_rate"].as_array().unwrap().len(), 320);
    // MAPPO's seed 2 on pp is still running: marl-eval would refuse its shorter run.
    let pp = &j["mpe"]["pp"]["mappo"];
    assert_eq!(pp.as_object().unwrap().len(), 2);
    assert!(pp["seed_2"].is_null());
    assert!(pp["seed_0"]["step_0"]["mean_step_reward"].is_array());
}

#[test]
fn marl_eval_keeps_the_steps_in_order_and_leaves_out_runs_it_cannot_read() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = |seed, write_absolute| synth::Spec {
        algo: "mappo",
        env: "pp",
        family: "mpe",
        seed,
        level: -1.5,
        evals: 12,
        write_final: true,
        write_absolute,
        complete: true,
    };
    synth::write_run(tmp.path(), &spec(0, true));
    synth::write_run(tmp.path(), &spec(1, false));
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let text = serde_json::to_string(&grdc_run::report::marl_eval::export(&r)).unwrap();
    // The keys of seed 0 in file order: step_0 … step_11, then absolute_metrics.
    let at = |k: &str| text.find(&format!("\"{k}\"")).unwrap_or_else(|| panic!("{k}: {text}"));
    let order: Vec<usize> = (0..12).map(|i| at(&format!("step_{i}"))).collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]), "{order:?}");
    assert!(at("absolute_metrics") > order[11]);
    assert!(!text.contains("seed_1"), "no absolute metric: left out");
    let problems = r.problems_markdown();
    assert!(problems.contains("left out of marl_eval.json"), "{problems}");
    // An unreadable absolute metric is one line, not also "missing".
    let seed0 = tmp.path().join("mappo_pp/0/eval/absolute.json");
    std::fs::write(&seed0, "{").unwrap();
    let problems = build_report(&[tmp.path().to_path_buf()], &opts()).problems_markdown();
    let lines: Vec<&str> =
        problems.lines().filter(|l| l.contains("0/eval/absolute.json")).collect();
    assert_eq!(lines.len(), 1, "{problems}");
    assert!(lines[0].contains("unreadable") && lines[0].contains("left out of marl_eval.json"));
}

#[test]
fn absolute_scores_and_empty_dirs() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let mut o = opts();
    o.score = ScoreSource::Absolute;
    let r = build_report(&[tmp.path().to_path_buf()], &o);
    // MAPPO seed 2 on pp has an absolute.json without final.json, but it is still running:
    // the file is of an end a crash cut short, and scores nothing.
    let pp = &r.tasks[0];
    assert_eq!(r.cell("mappo", pp).seeds, vec![0, 1]);
    assert!(r.table_markdown().contains("absolute-metric"));

    let empty = tempfile::tempdir().unwrap();
    let r = build_report(&[empty.path().to_path_buf(), empty.path().join("nope")], &opts());
    let text = r.to_markdown();
    assert!(text.contains("no run directories"), "{text}");
    assert!(text.contains("does not exist"), "{text}");
    // Each directory is named once: the missing one as missing only.
    assert_eq!(r.problems.len(), 2, "{:?}", r.problems);
    assert!(r.problems.iter().any(|p| p.path == empty.path() && p.message.contains("no run")));
}

#[test]
fn seeds_trained_with_different_configurations_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    for seed in 0..3 {
        let spec = synth::Spec {
            algo: "mappo",
            env: "pp",
            family: "mpe",
            seed,
            level: -1.0,
            evals: 2,
            write_final: true,
            write_absolute: true,
            complete: true,
        };
        let dir = synth::write_run(tmp.path(), &spec);
        let lr = if seed == 2 { "0.001" } else { "0.0007" };
        let config = format!("seed = {seed}\nthreads = {seed}\n[ppo]\nlr = {lr}\n");
        std::fs::write(dir.join("config.toml"), config).unwrap();
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let problems = r.problems_markdown();
    assert!(
        problems.contains(
            "mappo_pp: MAPPO on pp: its seeds were trained with different configurations \
             (config.toml): ppo.lr (0.0007: seeds 0, 1; 0.001: seed 2)"
        ),
        "{problems}"
    );
    // The scores stay in the table; the problem makes `--strict` fail.
    let pp = TaskId { family: "mpe".into(), env: "pp".into() };
    assert_eq!(r.cell("mappo", &pp).seeds, vec![0, 1, 2]);
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
}

#[test]
fn methods_under_different_protocols_are_named_and_kept_out_of_marl_eval() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, evals, episodes, lr) in [("mappo", 2, 32, 7), ("grdc", 5, 8, 5)] {
        for seed in 0..2 {
            let spec = synth::Spec::completed(algo, "pp", "mpe", seed, -1.0, evals);
            let dir = synth::write_run(tmp.path(), &spec);
            let config = format!(
                "seed = {seed}\ntotal_steps = {}\n[ppo]\nlr = 0.000{lr}\n[eval]\n\
                 interval = 1000\nepisodes = {episodes}\n",
                evals * 1000
            );
            std::fs::write(dir.join("config.toml"), config).unwrap();
        }
    }
    // The same protocol on another family keeps that family in the export.
    for algo in ["mappo", "grdc"] {
        let spec = synth::Spec::completed(algo, "protoss_5_vs_5", "smac", 0, 0.5, 3);
        synth::write_run(tmp.path(), &spec);
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let problems = r.problems_markdown();
    assert!(
        problems.contains(
            "pp: its methods were trained or evaluated under different protocols, so their \
             scores are not comparable: eval.episodes (32: MAPPO; 8: GRDC), total_steps \
             (2000: MAPPO; 5000: GRDC)"
        ),
        "{problems}"
    );
    assert!(!problems.contains("ppo.lr"), "training settings may differ: {problems}");
    assert!(
        problems.contains(
            "family `mpe` is left out of marl_eval.json: its runs have different numbers of \
             evaluations (mappo on pp (seeds 0, 1): 2 at steps 1000, 2000; grdc on pp (seeds 0, \
             1): 5 at steps 1000, 2000, …, 5000)"
        ),
        "{problems}"
    );
    let j = serde_json::to_value(grdc_run::report::marl_eval::export(&r)).unwrap();
    assert!(j.get("mpe").is_none() && j["smac"]["protoss_5_vs_5"]["grdc"]["seed_0"].is_object());
    // The report prints the protocol of every cell.
    let md = r.to_markdown();
    assert!(md.contains("## Protocol"), "{md}");
    assert!(
        md.contains("| pp | MAPPO | 2 | 2000 | — × — | 1000 | 32 | — | final (32 episodes) |"),
        "{md}"
    );
    assert!(
        md.contains("| pp | GRDC | 2 | 5000 | — × — | 1000 | 8 | — | final (32 episodes) |"),
        "{md}"
    );
}

#[test]
fn marl_eval_needs_the_same_methods_on_every_task() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, env) in [("mappo", "pp"), ("grdc", "pp"), ("mappo", "cn")] {
        let spec = synth::Spec::completed(algo, env, "mpe", 0, -1.0, 2);
        synth::write_run(tmp.path(), &spec);
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let problems = r.problems_markdown();
    assert!(
        problems.contains(
            "family `mpe` is left out of marl_eval.json: its tasks have different methods \
             (grdc, mappo on pp; mappo on cn)"
        ),
        "{problems}"
    );
    let j = serde_json::to_value(grdc_run::report::marl_eval::export(&r)).unwrap();
    assert!(j.get("mpe").is_none(), "{j}");
}

#[test]
fn runs_on_different_env_dynamics_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, seed, version) in [("mappo", 0, 1), ("mappo", 1, 1), ("grdc", 0, 2), ("grdc", 1, 0)]
    {
        let spec = synth::Spec::completed(algo, "pp", "mpe", seed, -1.0, 2);
        let dir = synth::write_run(tmp.path(), &spec);
        let path = dir.join("run.json");
        let mut m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        m["env_version"] = version.into();
        std::fs::write(&path, m.to_string()).unwrap();
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let problems = r.problems_markdown();
    // A run that recorded no version (a build before versions) is a version of its own.
    assert!(
        problems.contains(
            "env_version (1: MAPPO seeds 0, 1; 2: GRDC seed 0; unrecorded (1 or older): GRDC \
             seed 1)"
        ),
        "{problems}"
    );
    let md = r.to_markdown();
    let row = md.lines().find(|l| l.starts_with("| pp | GRDC |")).unwrap();
    let versions = format!("| 2 / unrecorded (1 or older) | {} |", grdc_run::rundir::BUILD_ID);
    assert!(row.contains(&versions), "{row}");
}

/// The SVG elements of a figure, in drawing order: `(tag, attributes, text)`.
fn svg_elements(svg: &str) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(open) = rest.find('<') {
        rest = &rest[open + 1..];
        let close = rest.find('>').unwrap();
        let head = &rest[..close];
        rest = &rest[close + 1..];
        if head.starts_with('/') {
            continue;
        }
        let tag = head.split_whitespace().next().unwrap_or("").to_string();
        let text = if tag == "text" {
            rest[..rest.find('<').unwrap()].trim().to_string()
        } else {
            String::new()
        };
        out.push((tag, head.to_string(), text));
    }
    out
}

fn attr<'a>(attrs: &'a str, name: &str) -> Option<&'a str> {
    let key = format!(" {name}=\"");
    let start = attrs.find(&key)? + key.len();
    Some(&attrs[start..start + attrs[start..].find('"')?])
}

/// The x coordinates of an element's `points`.
fn xs_of(attrs: &str) -> Vec<f64> {
    attr(attrs, "points")
        .unwrap_or("")
        .split_whitespace()
        .filter_map(|p| p.split(',').next()?.parse().ok())
        .collect()
}

/// The colour of the legend sample drawn just before the legend label starting `label`.
fn legend_colour(svg: &str, label: &str) -> String {
    let els = svg_elements(svg);
    let at = els.iter().position(|(t, _, text)| t == "text" && text.starts_with(label)).unwrap();
    let sample = els[..at].iter().rev().find(|(t, _, _)| t == "polyline").unwrap();
    attr(&sample.1, "stroke").unwrap().to_string()
}

/// GRDC on pp only, MAPPO on pp and protoss_5_vs_5; two seeds each, whose win rates early in
/// training are 0 and 12.5 %.
fn two_task_tree(root: &std::path::Path) {
    for seed in 0..2 {
        let win = if seed == 0 { 0.0 } else { 0.3 };
        for (algo, env, family, level) in [
            ("grdc", "pp", "mpe", -1.0 - 0.1 * seed as f64),
            ("mappo", "pp", "mpe", -1.5 - 0.1 * seed as f64),
            ("mappo", "protoss_5_vs_5", "smac", win),
        ] {
            synth::write_run(root, &synth::Spec::completed(algo, env, family, seed, level, 4));
        }
    }
}

#[test]
fn a_method_has_one_colour_in_every_figure() {
    let tmp = tempfile::tempdir().unwrap();
    two_task_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let out = tmp.path().join("report");
    r.write_all(&out, true).unwrap();
    let pp = std::fs::read_to_string(out.join("curves/pp.svg")).unwrap();
    let protoss = std::fs::read_to_string(out.join("curves/protoss_5_vs_5.svg")).unwrap();
    assert_eq!(legend_colour(&pp, "MAPPO ("), legend_colour(&protoss, "MAPPO ("));
    assert_ne!(legend_colour(&pp, "MAPPO ("), legend_colour(&pp, "GRDC ("));
}

#[test]
fn the_legend_sits_beside_the_data_and_bands_lie_under_every_line() {
    let tmp = tempfile::tempdir().unwrap();
    two_task_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let out = tmp.path().join("report");
    r.write_all(&out, true).unwrap();
    let svg = std::fs::read_to_string(out.join("curves/pp.svg")).unwrap();
    let els = svg_elements(&svg);
    let bands: Vec<usize> =
        els.iter().enumerate().filter(|(_, e)| e.0 == "polygon").map(|(i, _)| i).collect();
    assert_eq!(bands.len(), 2, "one band per method");
    let data_right =
        els.iter().filter(|e| e.0 == "polygon").flat_map(|e| xs_of(&e.1)).fold(0.0, f64::max);
    for label in ["GRDC (2 seeds)", "MAPPO (2 seeds)"] {
        let text = els.iter().find(|e| e.0 == "text" && e.2 == label).unwrap();
        let x: f64 = attr(&text.1, "x").unwrap().parse().unwrap();
        assert!(
            x > data_right,
            "legend label {label} at x = {x} lies over the data (right end {data_right})"
        );
    }
    // The lines of the means (polylines of one point per evaluation) come after every band.
    let first_line = els.iter().position(|e| e.0 == "polyline" && xs_of(&e.1).len() == 4).unwrap();
    assert!(bands.iter().all(|&b| b < first_line), "a band is drawn over a line");
    assert!(svg.contains("95% Student-t CI"), "the figure says what its band is");
}

#[test]
fn win_rate_bands_stay_inside_0_to_100_percent() {
    let tmp = tempfile::tempdir().unwrap();
    two_task_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let protoss = r.tasks.iter().find(|t| t.env == "protoss_5_vs_5").unwrap();
    let c = &r.curves(protoss)[0];
    // Seeds at 0 and 12.5 %: mean 6.25 %, and the t interval of two values reaches far below 0.
    assert_eq!(c.mean[0], 6.25);
    assert_eq!(c.lo[0], 0.0, "{c:?}");
    assert!(c.lo.iter().chain(&c.hi).all(|v| (0.0..=100.0).contains(v)), "{c:?}");
}

#[test]
fn png_figures_are_large_enough_for_print() {
    let tmp = tempfile::tempdir().unwrap();
    two_task_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let out = tmp.path().join("report");
    r.write_all(&out, true).unwrap();
    let png = std::fs::read(out.join("curves/pp.png")).unwrap();
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    // 6.4 × 4 inches at 300 dpi.
    assert_eq!((width, height), (1920, 1200));
}

#[test]
fn the_table_caption_names_the_seed_count_and_the_report_describes_its_figures() {
    let tmp = tempfile::tempdir().unwrap();
    two_task_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let md = r.table_markdown();
    assert!(md.contains("Mean ± standard deviation over 2 seeds of the final"), "{md}");
    synth::write_run(tmp.path(), &synth::Spec::completed("mappo", "pp", "mpe", 2, -1.7, 4));
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let md = r.table_markdown();
    assert!(md.contains("over seeds (pp: 3, protoss_5_vs_5: 2) of"), "{md}");
    let doc = r.to_markdown();
    assert!(doc.contains("## Learning curves") && doc.contains("band: 95% Student-t CI"), "{doc}");
}

#[test]
fn ablations_print_readable_names_and_machine_outputs_keep_the_raw_ones() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, level) in [("grdc", -1.2), ("grdc_no_pruning", -1.6)] {
        for seed in 0..2 {
            synth::write_run(
                tmp.path(),
                &synth::Spec::completed(algo, "pp", "mpe", seed, level, 3),
            );
        }
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let md = r.table_markdown();
    assert!(md.contains("| GRDC w/o pruning | "), "{md}");
    assert!(!md.contains("grdc_no_pruning"), "{md}");
    let tex = r.table_latex();
    assert!(tex.contains("GRDC w/o pruning & "), "{tex}");
    let aggregates = r.aggregates_markdown();
    assert!(aggregates.contains("| GRDC w/o pruning | "), "{aggregates}");
    assert!(r.table_csv().lines().any(|l| l.starts_with("grdc_no_pruning,pp,mpe,")));
    assert!(r.aggregates_csv().lines().any(|l| l.starts_with("grdc_no_pruning,iqm,")));
    let out = tmp.path().join("report");
    r.write_all(&out, true).unwrap();
    let json = std::fs::read_to_string(out.join("marl_eval.json")).unwrap();
    assert!(json.contains("\"grdc_no_pruning\"") && !json.contains("w/o"), "{json}");
    let svg = std::fs::read_to_string(out.join("curves/pp.svg")).unwrap();
    assert!(svg.contains("GRDC w/o pruning (2 seeds)"), "the legend");
}

#[test]
fn negative_numbers_in_the_latex_table_carry_a_math_minus() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let mut o = opts();
    o.paper = true;
    let r = build_report(&[tmp.path().join("grdc_pp"), tmp.path().join("mappo_pp")], &o);
    let tex = r.table_latex();
    // Mean step rewards of pp are negative: ours and the paper's rows.
    let grdc = tex.lines().find(|l| l.starts_with("GRDC & ")).unwrap();
    assert!(grdc.contains("\\textbf{$-$1."), "{grdc}");
    assert!(tex.contains("GRDC (paper) & $-$1.33 (0.06) \\\\"), "{tex}");
    let body: Vec<&str> = tex.lines().filter(|l| l.contains(" & ")).collect();
    for line in body {
        let bare = line.replace("$-$", "");
        assert!(
            !bare.chars().zip(bare.chars().skip(1)).any(|(a, b)| a == '-' && b.is_ascii_digit()),
            "{line}"
        );
    }
}

/// A method named with a comma or a quote stays one CSV field (RFC 4180 quoting), so the
/// columns after it keep their places.
#[test]
fn csv_outputs_quote_a_method_with_a_comma() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, level) in [("m,\"x", -1.2), ("mappo", -1.6)] {
        for seed in 0..2 {
            synth::write_run(
                tmp.path(),
                &synth::Spec::completed(algo, "pp", "mpe", seed, level, 3),
            );
        }
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let quoted = "\"m,\"\"x\",";
    let table = r.table_csv();
    let header = table.lines().next().unwrap().matches(',').count();
    let row = table.lines().find(|l| l.starts_with(quoted)).unwrap_or_else(|| panic!("{table}"));
    assert!(row[quoted.len()..].starts_with("pp,mpe,"), "{row}");
    assert_eq!(row[quoted.len()..].matches(',').count() + 1, header, "{row}");
    let agg = r.aggregates_csv();
    let width = agg.lines().next().unwrap().matches(',').count();
    let iqm = agg.lines().find(|l| l.starts_with(quoted)).unwrap_or_else(|| panic!("{agg}"));
    assert_eq!(iqm[quoted.len()..].matches(',').count() + 1, width, "{iqm}");
    let poi = agg
        .lines()
        .find(|l| l.starts_with("mappo,\"p_improvement_over_m,\"\"x\","))
        .unwrap_or_else(|| panic!("{agg}"));
    assert_eq!(poi.matches(',').count(), width + 1, "{poi}: one comma inside quotes");
}

/// Runs with the same number of evaluations at other steps are listed with their own steps
/// when a family is left out of marl_eval.json, not with those of the first such run.
#[test]
fn a_family_left_out_of_marl_eval_lists_each_schedule_with_its_steps() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, evals) in [("grdc", 2), ("tarmac", 1), ("commnet", 1)] {
        let dir = synth::write_run(
            tmp.path(),
            &synth::Spec::completed(algo, "pp", "mpe", 0, -1.0, evals),
        );
        if algo == "commnet" {
            // Its periodic evaluation at step 500 instead of 1000 (the final one stays at
            // 1000): two evaluations, as grdc's, at other steps.
            let path = dir.join("metrics.jsonl");
            let rows = std::fs::read_to_string(&path).unwrap();
            std::fs::write(&path, rows.replace("{\"env_step\":1000,", "{\"env_step\":500,"))
                .unwrap();
        }
    }
    let problems = build_report(&[tmp.path().to_path_buf()], &opts()).problems_markdown();
    assert!(
        problems.contains(
            "its runs have different numbers of evaluations (tarmac on pp (seed 0): 1 at steps \
             1000; commnet on pp (seed 0): 2 at steps 500, 1000; grdc on pp (seed 0): 2 at \
             steps 1000, 2000)"
        ),
        "{problems}"
    );
}

/// Seeds evaluated at no common step give no learning curve, and the report says there is
/// no figure rather than listing an empty one.
#[test]
fn seeds_without_a_common_evaluation_step_draw_no_curve() {
    let tmp = tempfile::tempdir().unwrap();
    for seed in 0..2 {
        let dir = synth::write_run(
            tmp.path(),
            &synth::Spec::completed("mappo", "pp", "mpe", seed, -1.0, 2),
        );
        if seed == 1 {
            let path = dir.join("metrics.jsonl");
            let rows = std::fs::read_to_string(&path).unwrap();
            let shifted = rows
                .replace("{\"env_step\":1000,", "{\"env_step\":1500,")
                .replace("{\"env_step\":2000,", "{\"env_step\":2500,");
            std::fs::write(&path, shifted).unwrap();
        }
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let pp = TaskId { family: "mpe".into(), env: "pp".into() };
    assert!(r.curves(&pp).is_empty());
    let md = r.to_markdown();
    assert!(md.contains("- pp: no figure (no evaluation to plot)"), "{md}");
}

#[test]
fn every_method_of_a_tie_for_the_best_is_bold() {
    let tmp = tempfile::tempdir().unwrap();
    // RODE and SR-MARL score the same on every seed; MAPPO lower.
    for (algo, level) in [("mappo", -1.5), ("rode", -1.2), ("srmarl", -1.2)] {
        for seed in 0..2 {
            synth::write_run(
                tmp.path(),
                &synth::Spec::completed(algo, "cn", "mpe", seed, level, 2),
            );
        }
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let md = r.table_markdown();
    let bold = |name: &str| md.lines().any(|l| l.starts_with(&format!("| {name} | **")));
    assert!(bold("RODE") && bold("SR-MARL") && !bold("MAPPO"), "{md}");
    let tex = r.table_latex();
    assert_eq!(tex.matches("\\textbf{").count(), 2, "{tex}");
}

/// Replace the value of `key` in the row of `env_step` that holds it (one line of
/// `metrics.jsonl`) by `value`, verbatim.
fn corrupt_metric(dir: &std::path::Path, env_step: u64, key: &str, value: &str) {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let head = format!("{{\"env_step\":{env_step},");
    let member = format!("\"{key}\":");
    let mut done = false;
    let lines: Vec<String> = text
        .lines()
        .map(|l| {
            let Some(at) = l.find(&member).filter(|_| l.starts_with(&head) && !done) else {
                return l.to_string();
            };
            done = true;
            let start = at + member.len();
            let end = start + l[start..].find([',', '}']).unwrap();
            format!("{}{value}{}", &l[..start], &l[end..])
        })
        .collect();
    assert!(done, "no row of step {env_step} with {key}");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
}

/// Runs that change their task (`env_params`) keep their column, but the Protocol table
/// lists the parameters, and the (paper) rows are said to be of another task.
#[test]
fn env_params_a_task_was_trained_with_are_named_beside_the_paper() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    for algo in ["grdc", "mappo"] {
        for seed in 0..3 {
            let dir = tmp.path().join(format!("{algo}_pp/{seed}"));
            let config = format!("seed = {seed}\n[env_params]\nvision_radius = 0.5\n");
            std::fs::write(dir.join("config.toml"), config).unwrap();
        }
    }
    let mut o = opts();
    o.paper = true;
    let r = build_report(&[tmp.path().to_path_buf()], &o);
    let md = r.table_markdown();
    assert!(
        md.contains(
            "Our pp runs set `vision_radius = 0.5`, which the task of the (paper) rows does \
             not: those rows are of another task."
        ),
        "{md}"
    );
    assert!(!md.contains("Our protoss_5_vs_5 runs"), "{md}");
    // The preset's own value, given explicitly, is the task itself.
    for algo in ["grdc", "mappo"] {
        for seed in 0..3 {
            let dir = tmp.path().join(format!("{algo}_pp/{seed}"));
            let config = format!("seed = {seed}\n[env_params]\nvision_radius = 0.3\n");
            std::fs::write(dir.join("config.toml"), config).unwrap();
        }
    }
    let md = build_report(&[tmp.path().to_path_buf()], &o).table_markdown();
    assert!(!md.contains("Our pp runs"), "{md}");
    let out = tmp.path().join("report");
    r.write_all(&out, false).unwrap();
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let row = report.lines().find(|l| l.starts_with("| pp | GRDC |")).unwrap();
    assert!(row.contains("| vision_radius = 0.5 |"), "{row}");
    let row = report.lines().find(|l| l.starts_with("| protoss_5_vs_5 | GRDC |")).unwrap();
    assert!(row.contains("| — | "), "{row}");
}

/// A configuration of `total_steps` for a synthetic run.
fn set_budget(dir: &std::path::Path, seed: u64, total_steps: u64) {
    let config = format!("seed = {seed}\ntotal_steps = {total_steps}\n");
    std::fs::write(dir.join("config.toml"), config).unwrap();
}

/// A run of a seed outside `--seeds` enters no consistency or protocol check and none of
/// its own problems; it is a note, and `--strict` (`is_complete`) passes.
#[test]
fn a_seed_left_out_enters_no_consistency_or_protocol_check() {
    let tmp = tempfile::tempdir().unwrap();
    for seed in 0..4 {
        let mut spec = synth::Spec::completed("mappo", "pp", "mpe", seed, -1.5, 3);
        // Seed 3: another budget, and still running without a final evaluation.
        spec.complete = seed != 3;
        spec.write_final = seed != 3;
        let dir = synth::write_run(tmp.path(), &spec);
        set_budget(&dir, seed, if seed == 3 { 400_000 } else { 3000 });
        let dir = synth::write_run(
            tmp.path(),
            &synth::Spec::completed("grdc", "pp", "mpe", seed, -1.2, 3),
        );
        set_budget(&dir, seed, 3000);
    }
    let all = build_report(&[tmp.path().to_path_buf()], &opts());
    assert!(all.problems_markdown().contains("different protocols"), "the check itself works");
    let r = build_report(
        &[tmp.path().to_path_buf()],
        &ReportOptions { expected_seeds: Some(vec![0, 1, 2]), ..opts() },
    );
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    assert!(r.is_complete());
    assert_eq!(r.notes.len(), 2, "one per method: {:?}", r.notes);
    assert!(r.notes.iter().all(|n| n.message.contains("seed 3 is not among --seeds")));
    let md = r.problems_markdown();
    assert!(md.contains("Nothing missing") && md.contains("seed 3 is not among --seeds"), "{md}");
}

/// The curves are over exactly the runs of the table: an unfinished seed without a score
/// is in neither.
#[test]
fn curves_use_the_runs_of_the_table() {
    let tmp = tempfile::tempdir().unwrap();
    synth::table_tree(tmp.path());
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let pp = TaskId { family: "mpe".into(), env: "pp".into() };
    assert_eq!(r.cell("mappo", &pp).seeds, vec![0, 1]);
    let curves = r.curves(&pp);
    let mappo = curves.iter().find(|c| c.algo == "mappo").unwrap();
    assert_eq!(mappo.seeds, 2, "the running seed 2 has no score: it is not on the curve");
    let out = tmp.path().join("report");
    r.write_all(&out, true).unwrap();
    let svg = std::fs::read_to_string(out.join("curves/pp.svg")).unwrap();
    assert!(svg.contains("MAPPO (2 seeds)") && !svg.contains("MAPPO (3 seeds)"), "legend");
}

/// Seeds of one method with different budgets are named once, by the cell's check, with
/// their seeds; the protocol check names seeds where it names a method on two sides.
#[test]
fn seeds_of_one_method_that_differ_are_named_by_seed_once() {
    let tmp = tempfile::tempdir().unwrap();
    for seed in 0..4 {
        let spec = synth::Spec::completed("mappo", "pp", "mpe", seed, -1.5, 3);
        let dir = synth::write_run(tmp.path(), &spec);
        set_budget(&dir, seed, if seed == 3 { 400_000 } else { 3000 });
    }
    let problems = build_report(&[tmp.path().to_path_buf()], &opts()).problems_markdown();
    assert!(!problems.contains("different protocols"), "{problems}");
    assert!(
        problems.contains(
            "MAPPO on pp: its seeds were trained with different configurations \
             (config.toml): total_steps (3000: seeds 0–2; 400000: seed 3)"
        ),
        "{problems}"
    );
    for seed in 0..2 {
        let spec = synth::Spec::completed("grdc", "pp", "mpe", seed, -1.2, 3);
        set_budget(&synth::write_run(tmp.path(), &spec), seed, 3000);
    }
    let problems = build_report(&[tmp.path().to_path_buf()], &opts()).problems_markdown();
    assert!(
        problems.contains("total_steps (3000: GRDC, MAPPO (seeds 0–2); 400000: MAPPO (seed 3))"),
        "{problems}"
    );
}

/// A directory that exists but holds no run is a problem, also beside others that hold runs.
#[test]
fn a_directory_without_runs_is_a_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    synth::write_run(&runs, &synth::Spec::completed("mappo", "pp", "mpe", 0, -1.5, 2));
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(empty.join("sub")).unwrap();
    let r = build_report(&[runs, empty.clone()], &opts());
    let p: Vec<_> = r.problems.iter().filter(|p| p.path == empty).collect();
    assert_eq!(p.len(), 1, "{:?}", r.problems);
    assert!(p[0].message.contains("holds no run"), "{p:?}");
    assert!(!r.is_complete());
}

/// Overwrite a run's final evaluation with episodes of one mean step reward.
fn final_score(dir: &std::path::Path, mean_step_reward: f64) {
    use grdc_run::evalfile::{Episode, EvalFile, EvalKind};
    let eps: Vec<Episode> = (0..4)
        .map(|_| Episode { episode_return: mean_step_reward * 25.0, length: 25, won: None })
        .collect();
    let e = EvalFile::from_episodes(EvalKind::Final, 2000, 2000, true, 1, &eps).unwrap();
    e.write(&dir.join("eval")).unwrap();
}

/// Small scores get the decimals their column needs, and no cell is a negative zero.
#[test]
fn small_scores_keep_their_digits_and_never_print_a_negative_zero() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, env, score) in [
        ("grdc", "pp", -0.004),
        ("mappo", "pp", -0.005),
        ("grdc", "cn", -0.00004),
        ("mappo", "cn", -1.5),
    ] {
        for seed in 0..2 {
            let spec = synth::Spec::completed(algo, env, "mpe", seed, -1.0, 2);
            final_score(&synth::write_run(tmp.path(), &spec), score);
        }
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let md = r.table_markdown();
    assert!(md.contains("| Method | cn | pp |"), "{md}");
    assert!(md.contains("| GRDC | **0.00 ± 0.00** | **-0.0040 ± 0.0000** |"), "{md}");
    assert!(md.contains("| MAPPO | -1.50 ± 0.00 | -0.0050 ± 0.0000 |"), "{md}");
    let tex = r.table_latex();
    assert!(
        tex.contains("GRDC & \\textbf{0.00 $\\pm$ 0.00} & \\textbf{$-$0.0040 $\\pm$ 0.0000}"),
        "{tex}"
    );
    assert!(!md.contains("-0.00 ") && !tex.contains("$-$0.00 "), "{md}\n{tex}");
    // The CSV keeps every digit.
    let csv = r.table_csv();
    let row = csv.lines().find(|l| l.starts_with("grdc,cn,")).unwrap();
    let mean: f64 = row.split(',').nth(6).unwrap().parse().unwrap();
    assert!((mean + 0.00004).abs() < 1e-12, "{row}");
}

/// The legend colour of `label` in the figure of `task` of a report of `dirs`.
fn colour_in_report(dirs: &[std::path::PathBuf], task: &str, label: &str) -> String {
    let r = build_report(dirs, &opts());
    let out = tempfile::tempdir().unwrap();
    r.write_all(out.path(), true).unwrap();
    let svg = std::fs::read_to_string(out.path().join(format!("curves/{task}.svg"))).unwrap();
    legend_colour(&svg, label)
}

/// A method of the toolkit has one colour in every report, whatever else it holds; a name
/// of no toolkit method one derived from the name.
#[test]
fn a_method_has_one_colour_in_every_report() {
    let tmp = tempfile::tempdir().unwrap();
    for (algo, level) in [("grdc", -1.2), ("mappo", -1.5), ("my_method", -1.4)] {
        for seed in 0..2 {
            let spec = synth::Spec::completed(algo, "pp", "mpe", seed, level, 3);
            synth::write_run(tmp.path(), &spec);
        }
    }
    let mappo = tmp.path().join("mappo_pp");
    let (grdc, mine) = (tmp.path().join("grdc_pp"), tmp.path().join("my_method_pp"));
    let alone = colour_in_report(std::slice::from_ref(&mappo), "pp", "MAPPO (");
    let with = colour_in_report(&[grdc.clone(), mappo.clone()], "pp", "MAPPO (");
    assert_eq!(alone, with);
    assert_eq!(alone, "#000000", "MAPPO is black");
    let grdc_colour = colour_in_report(&[grdc, mappo.clone()], "pp", "GRDC (");
    assert_eq!(grdc_colour, "#D55E00", "GRDC is vermilion");
    let mine_alone = colour_in_report(std::slice::from_ref(&mine), "pp", "my_method (");
    let mine_with = colour_in_report(&[mappo, mine], "pp", "my_method (");
    assert_eq!(mine_alone, mine_with);
}

/// A corrupt evaluation row is named with its seed, and so are the runs of each schedule
/// when a family is left out of marl_eval.json; the curve says which step it leaves out.
#[test]
fn a_corrupt_evaluation_row_is_named_with_its_seed() {
    let tmp = tempfile::tempdir().unwrap();
    for algo in ["grdc", "mappo"] {
        for seed in 0..3 {
            let spec = synth::Spec::completed(algo, "pp", "mpe", seed, -1.5, 4);
            let dir = synth::write_run(tmp.path(), &spec);
            if algo == "mappo" && seed == 1 {
                corrupt_metric(&dir, 2000, "eval/mean_step_reward", "\"oops\"");
            }
        }
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let problems = r.problems_markdown();
    assert!(
        problems.contains(
            "(mappo on pp (seed 1): 3 at steps 1000, 3000, 4000; grdc on pp (seeds 0–2), \
             mappo on pp (seeds 0, 2): 4 at steps 1000, 2000, 3000, 4000)"
        ),
        "{problems}"
    );
    assert!(problems.contains("mappo_pp/1/metrics.jsonl: line "), "{problems}");
    let md = r.to_markdown();
    assert!(
        md.contains("  - MAPPO: step 2000 left out (no usable evaluation of seed 1 there)"),
        "{md}"
    );
    let pp = &r.tasks[0];
    let mappo = r.curves(pp).into_iter().find(|c| c.algo == "mappo").unwrap();
    assert_eq!(mappo.steps, vec![1000, 3000, 4000]);
}

/// Tasks are ordered particle tasks first, then SMAC, each by name with numbers compared
/// as numbers (race, then unit counts).
#[test]
fn tasks_are_ordered_by_family_then_name() {
    let tmp = tempfile::tempdir().unwrap();
    for (env, family) in [
        ("protoss_10_vs_10", "smac"),
        ("pp3", "mpe"),
        ("terran_5_vs_5", "smac"),
        ("protoss_5_vs_5", "smac"),
        ("cn", "mpe"),
        ("pp", "mpe"),
    ] {
        synth::write_run(tmp.path(), &synth::Spec::completed("mappo", env, family, 0, 0.4, 2));
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let envs: Vec<&str> = r.tasks.iter().map(|t| t.env.as_str()).collect();
    assert_eq!(envs, ["cn", "pp", "pp3", "protoss_5_vs_5", "protoss_10_vs_10", "terran_5_vs_5"]);
    let md = r.table_markdown();
    assert!(md.starts_with("| Method | cn | pp | pp3 | protoss_5_vs_5 (%) |"), "{md}");
}

/// Cut the last line of a run's `metrics.jsonl` in the middle, as a crash mid-write does.
fn tear_last_line(dir: &std::path::Path) {
    let path = dir.join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.truncate(text.len() - 20);
    std::fs::write(&path, text).unwrap();
}

/// A torn last metrics line is a partial write for a running run (a note), a problem for a
/// finished one.
#[test]
fn a_torn_last_line_is_expected_of_a_running_run_only() {
    let tmp = tempfile::tempdir().unwrap();
    for (seed, running) in [(0, true), (1, false)] {
        let mut spec = synth::Spec::completed("mappo", "pp", "mpe", seed, -1.5, 3);
        spec.complete = !running;
        tear_last_line(&synth::write_run(tmp.path(), &spec));
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let torn: Vec<_> = r.problems.iter().filter(|p| p.path.ends_with("metrics.jsonl")).collect();
    assert_eq!(torn.len(), 1, "{:?}", r.problems);
    assert!(torn[0].path.ends_with("mappo_pp/1/metrics.jsonl"), "{torn:?}");
    assert!(torn[0].message.contains("invalid JSON"), "{torn:?}");
    let note = r.notes.iter().find(|n| n.path.ends_with("mappo_pp/0/metrics.jsonl"));
    let note = note.unwrap_or_else(|| panic!("{:?}", r.notes));
    assert!(note.message.contains("partial write of a run still running"), "{note:?}");
    // The run itself is still unfinished: that stays a problem.
    assert!(r.problems.iter().any(|p| p.message.contains("status running")));
}

/// Runs evaluated once (an `eval.interval` as long as the budget) get points, and the
/// report says so rather than showing them as curves.
#[test]
fn a_single_evaluation_is_named_as_points() {
    let tmp = tempfile::tempdir().unwrap();
    for seed in 0..2 {
        synth::write_run(tmp.path(), &synth::Spec::completed("grdc", "pp", "mpe", seed, -1.0, 1));
    }
    let r = build_report(&[tmp.path().to_path_buf()], &opts());
    let pp = TaskId { family: "mpe".into(), env: "pp".into() };
    assert!(r.curves(&pp).iter().all(|c| c.steps.len() == 1), "one step each");
    let md = r.to_markdown();
    assert!(md.contains("one evaluation step only"), "{md}");
    let many = tempfile::tempdir().unwrap();
    synth::table_tree(many.path());
    let md = build_report(&[many.path().join("mappo_pp")], &opts()).to_markdown();
    assert!(!md.contains("one evaluation step only"), "{md}");
}
