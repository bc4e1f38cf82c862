//! A sweep file on disk expands into jobs whose run directories follow the layout.

use grdc_run::sweep::{Emit, SweepPlan, emit, parse_seeds};

#[test]
fn sweep_file_expands_to_independent_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("table1.toml");
    std::fs::write(
        &file,
        "[sweep]\nalgos = [\"grdc\", \"mappo\", \"masia\"]\nenvs = [\"cn\", \"pp\"]\nseeds = \"0..4\"\nruns_root = \"out\"\n",
    )
    .unwrap();
    let plan = SweepPlan::from_file(&file, "./grdc").unwrap();
    assert_eq!(plan.jobs.len(), 3 * 2 * 5);
    assert_eq!(plan.jobs[0].out, std::path::Path::new("out/table1/cn_grdc/0"));
    let mut outs: Vec<_> = plan.jobs.iter().map(|j| j.out.clone()).collect();
    outs.sort();
    outs.dedup();
    assert_eq!(outs.len(), plan.jobs.len(), "run directories are distinct");
    let slurm = emit(&plan, Emit::Slurm);
    assert!(slurm.contains("#SBATCH --array=0-29\n"));
    assert_eq!(slurm.matches(") exec ./grdc train").count(), 30);
    assert!(slurm.contains("--seed 4 --out out/table1 --resume-if-exists"), "{slurm}");
    assert_eq!(parse_seeds("0..4").unwrap().len(), 5);
    assert!(
        SweepPlan::from_file(&dir.path().join("missing.toml"), "grdc")
            .unwrap_err()
            .to_string()
            .contains("missing.toml")
    );
}
