//! The option tables of `docs/algorithms/*.md` (`| key | default | … |`) state the built-in
//! defaults: every value they give equals `TrainConfig::default()` serialised, and every
//! option of the configuration is in one of them.

use std::collections::BTreeMap;
use std::path::Path;

use grdc_run::config::flatten;
use grdc_run::train::TrainConfig;

/// Top-level keys whose default is derived when the run starts (`<env>_<method>`, the
/// `--algo` preset) or that have none (`env_params`): their table rows say so in words.
const DERIVED: &[&str] = &["experiment", "method", "env_params"];

/// A documented default: the page, its line and the value as written.
#[derive(Debug)]
struct Documented {
    page: String,
    line: usize,
    value: String,
}

/// The section a table's bare keys belong to: the last heading above it that names one
/// (`### \`[grdc]\` options`, `## Options (\`[roma]\`)`); `None` for full dotted keys.
fn section_of(heading: &str) -> Option<String> {
    let start = heading.find("`[")? + 2;
    let end = start + heading[start..].find("]`")?;
    Some(heading[start..end].to_string())
}

/// The cells of a table row, trimmed.
fn cells(line: &str) -> Vec<&str> {
    line.trim().trim_matches('|').split('|').map(str::trim).collect()
}

/// The backticked names of a key cell (`` `ppo.lr`, `ppo.critic_lr` ``).
fn keys_of(cell: &str) -> Vec<String> {
    cell.split(',').map(|k| k.trim().trim_matches('`').to_string()).collect()
}

/// The values of a default cell, one per key: `32, 200`; a note in parentheses after a
/// value (`1 (\`tarmac\`, \`dgn\`: 2)`, `0 (all cores)`) is not part of it.
fn values_of(cell: &str) -> Vec<String> {
    let mut values = Vec::new();
    let (mut depth, mut current) = (0usize, String::new());
    for c in cell.chars() {
        match c {
            '(' => depth += 1,
            ')' => depth = depth.saturating_sub(1),
            ',' if depth == 0 => values.push(std::mem::take(&mut current)),
            _ if depth == 0 => current.push(c),
            _ => {}
        }
    }
    values.push(current);
    values.into_iter().map(|v| v.trim().to_string()).collect()
}

/// Every documented default of the option tables of `dir`'s pages, by dotted key.
fn documented(dir: &Path) -> BTreeMap<String, Documented> {
    let mut out = BTreeMap::new();
    let mut pages: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    pages.sort();
    for page in pages.iter().filter(|p| p.extension().is_some_and(|x| x == "md")) {
        let name = page.file_name().unwrap().to_string_lossy().to_string();
        let text = std::fs::read_to_string(page).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let mut section = None;
        let mut i = 0;
        while i < lines.len() {
            if lines[i].starts_with('#') {
                section = section_of(lines[i]);
            }
            let header = cells(lines[i]);
            if !(header.len() >= 3 && header[0] == "key" && header[1] == "default") {
                i += 1;
                continue;
            }
            i += 2;
            while i < lines.len() && lines[i].starts_with('|') {
                let row = cells(lines[i]);
                let keys = keys_of(row[0]);
                let values = values_of(row[1]);
                let full = |k: &str| match &section {
                    Some(s) => format!("{s}.{k}"),
                    None => k.to_string(),
                };
                let derived = |k: &str| DERIVED.iter().any(|d| k.starts_with(d));
                // A row of one derived key explains its default in words.
                if !(keys.len() == 1 && derived(&keys[0])) {
                    assert_eq!(keys.len(), values.len(), "{name}:{}: {}", i + 1, lines[i]);
                    for (k, v) in keys.iter().zip(values).filter(|(k, _)| !derived(k)) {
                        let doc = Documented { page: name.clone(), line: i + 1, value: v };
                        // A key documented twice would have only its last row checked.
                        if let Some(first) = out.insert(full(k), doc) {
                            panic!(
                                "{name}:{}: `{}` is documented already at {}:{}",
                                i + 1,
                                full(k),
                                first.page,
                                first.line
                            );
                        }
                    }
                }
                i += 1;
            }
        }
    }
    out
}

/// A documented value as TOML: `50 000` → 50000, `` `huber` `` and `"rollout"` → strings.
pub(crate) fn parse_documented(text: &str) -> toml::Value {
    let plain: String = text.chars().filter(|c| !c.is_whitespace()).collect();
    let plain = plain.trim_matches('`');
    if let Ok(v) = plain.parse::<bool>() {
        return toml::Value::Boolean(v);
    }
    if let Ok(v) = plain.parse::<i64>() {
        return toml::Value::Integer(v);
    }
    if let Ok(v) = plain.parse::<f64>() {
        return toml::Value::Float(v);
    }
    toml::Value::String(plain.trim_matches('"').to_string())
}

/// Equal as documented: numbers by value (a table writes `1` for `1.0` and `5e-4` for an
/// `f32` option), everything else exactly.
pub(crate) fn same(documented: &toml::Value, actual: &toml::Value) -> bool {
    let number = |v: &toml::Value| match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(f) => Some(*f),
        _ => None,
    };
    match (number(documented), number(actual)) {
        (Some(a), Some(b)) => (a - b).abs() <= 1e-6 * b.abs().max(1e-30),
        _ => documented == actual,
    }
}

#[test]
fn the_documented_defaults_are_the_built_in_ones_and_cover_every_option() {
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/algorithms");
    let table = documented(&docs);
    let defaults = toml::Table::try_from(TrainConfig::default()).unwrap();
    let actual: BTreeMap<String, toml::Value> =
        flatten(&defaults).into_iter().map(|(k, v)| (k.join("."), v)).collect();
    let mut wrong = Vec::new();
    for (key, doc) in &table {
        match actual.get(key) {
            None => wrong.push(format!("{}:{}: `{key}` is no option", doc.page, doc.line)),
            Some(v) if !same(&parse_documented(&doc.value), v) => wrong.push(format!(
                "{}:{}: `{key}` documented as {}, the default is {v}",
                doc.page, doc.line, doc.value
            )),
            Some(_) => {}
        }
    }
    for key in actual.keys() {
        if !table.contains_key(key) && !DERIVED.iter().any(|d| key.starts_with(d)) {
            wrong.push(format!("`{key}` is in no option table of docs/algorithms"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
