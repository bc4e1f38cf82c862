//! Table 1 of the GRDC paper, typed into `data/paper_table1.toml`, for side-by-side display.

use serde::Deserialize;

const PAPER_TOML: &str = include_str!("../../data/paper_table1.toml");

/// One published value: mean and standard deviation over the paper's seeds.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct PaperValue {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
}

/// The paper's table: methods × tasks.
#[derive(Debug, Clone, PartialEq)]
pub struct PaperTable {
    /// Citation of the source.
    pub source: String,
    /// Number of seeds behind each value.
    pub seeds: u32,
    /// Task names as the paper writes them (`cn`, `pp`, `protoss_5v5`, …).
    pub tasks: Vec<String>,
    /// `(method as printed, values per task)`.
    pub rows: Vec<(String, Vec<PaperValue>)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    source: String,
    seeds: u32,
    tasks: Vec<String>,
    rows: Vec<RawRow>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRow {
    method: String,
    values: Vec<[f64; 2]>,
}

impl PaperTable {
    /// The embedded table.
    pub fn load() -> Self {
        let raw: Raw = toml::from_str(PAPER_TOML)
            .expect("data/paper_table1.toml is valid (checked by a test)");
        let rows = raw
            .rows
            .into_iter()
            .map(|r| {
                (
                    r.method,
                    r.values.into_iter().map(|[mean, std]| PaperValue { mean, std }).collect(),
                )
            })
            .collect();
        Self { source: raw.source, seeds: raw.seeds, tasks: raw.tasks, rows }
    }

    /// The value of `method` (any spelling: case, `-` and `_` ignored) on `task` (our env
    /// name or the paper's: `protoss_5_vs_5` matches `protoss_5v5`).
    pub fn value(&self, method: &str, task: &str) -> Option<PaperValue> {
        let t = self.tasks.iter().position(|x| normalise_task(x) == normalise_task(task))?;
        let row =
            self.rows.iter().find(|(m, _)| normalise_method(m) == normalise_method(method))?;
        row.1.get(t).copied()
    }
}

/// Method names compared without case, `-` and `_` (`SR-MARL` = `sr_marl`).
pub fn normalise_method(m: &str) -> String {
    m.chars().filter(|c| *c != '-' && *c != '_').flat_map(char::to_lowercase).collect()
}

/// Task names compared in the paper's spelling (`protoss_5_vs_5` → `protoss_5v5`).
pub fn normalise_task(t: &str) -> String {
    t.to_lowercase().replace("_vs_", "v")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_complete_and_matches_the_text() {
        let t = PaperTable::load();
        assert_eq!(t.tasks.len(), 11);
        assert_eq!(t.rows.len(), 7);
        for (m, v) in &t.rows {
            assert_eq!(v.len(), 11, "{m}");
        }
        // Values quoted in the paper's prose.
        assert_eq!(t.value("grdc", "cn").unwrap().mean, -2.29);
        assert_eq!(t.value("GRDC", "pp").unwrap().mean, -1.33);
        assert_eq!(t.value("grdc", "protoss_5_vs_5").unwrap().mean, 71.88);
        assert_eq!(
            t.value("sr_marl", "terran_10v10").unwrap(),
            PaperValue { mean: 32.03, std: 7.38 }
        );
        assert_eq!(t.value("masia", "terran_10v10").unwrap().mean, 63.28);
        assert!(t.value("nope", "cn").is_none());
    }
}
