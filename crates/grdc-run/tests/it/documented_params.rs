//! The parameter lists of `docs/envs/*.md` (`` `episode_limit` (200), `step_mul` (8), … ``)
//! state the presets' values: every value they give equals the parameters the registry
//! resolves for the preset named, and every parameter is listed. (Here rather than in
//! grdc-envs so that the docs' values are read by one parser, `documented_defaults`'.)

use std::path::Path;

use grdc_envs::registry;

use crate::documented_defaults::{parse_documented as parse, same};

/// `(name, value)` of every `` `name` (value …) `` of `text`; the value ends at `;`, `|`
/// or `)` (`` `contacts` ("cutoff"; "exact" for …) `` → `"cutoff"`). A name without a
/// value in parentheses (`race`, `unit_types`) is listed with `None`.
fn listed(text: &str) -> Vec<(String, Option<String>)> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(start) = rest.find('`') {
        let after = &rest[start + 1..];
        let Some(end) = after.find('`') else { break };
        let name = &after[..end];
        rest = &after[end + 1..];
        if !name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_') {
            continue;
        }
        let value = rest.strip_prefix(" (").map(|v| {
            let stop = v.find([';', '|', ')']).unwrap_or(v.len());
            v[..stop].trim().trim_matches('`').to_string()
        });
        if value.is_some() {
            // The parentheses hold the value and notes (`U(−1,1)²` among them), not names.
            rest = &rest[closing(rest)..];
        }
        out.push((name.to_string(), value));
    }
    out
}

/// The byte index after the `)` that closes the first `(` of `text`.
fn closing(text: &str) -> usize {
    let mut depth = 0usize;
    for (i, c) in text.char_indices() {
        match c {
            '(' => depth += 1,
            ')' if depth <= 1 => return i + 1,
            ')' => depth -= 1,
            _ => {}
        }
    }
    text.len()
}

/// The paragraph below the heading `heading` of `page` (up to the next blank line), on one
/// line.
fn paragraph(page: &str, heading: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/envs").join(page);
    let text = std::fs::read_to_string(path).unwrap();
    let below = &text[text.find(heading).unwrap_or_else(|| panic!("{page}: {heading}"))..];
    let body = below.split_once("\n\n").unwrap().1;
    body.split("\n\n").next().unwrap().replace('\n', " ")
}

#[test]
fn the_documented_parameters_are_the_presets_and_cover_every_parameter() {
    let mut wrong = Vec::new();
    for (page, heading, env) in [
        ("particle.md", "### Parameters (`SpreadParams`)", "cn"),
        ("particle.md", "### Parameters (`TagParams`)", "pp"),
        ("smac.md", "## 12. Parameters (`SmacParams`", "protoss_5_vs_5"),
    ] {
        let params = (registry::entry(env).unwrap().params)(&toml::Table::new()).unwrap();
        let docs = listed(&paragraph(page, heading));
        for (name, value) in &docs {
            match (params.get(name), value) {
                (None, _) => wrong.push(format!("{page}: `{name}` is no parameter of {env}")),
                (Some(v), Some(doc)) if !same(&parse(doc), v) => {
                    wrong.push(format!("{page}: `{name}` documented as {doc}, {env} has {v}"))
                }
                _ => {}
            }
        }
        for name in params.keys() {
            if !docs.iter().any(|(n, _)| n == name) {
                wrong.push(format!("{page}: parameter `{name}` of {env} is not listed"));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
