//! "Did you mean" hints for a mistyped name (an env, a preset): the known name that reads the
//! same ignoring case, `_` and `-` (`GRDC`, `sr_marl`), else the one within a small edit
//! distance (`protoss_5v5` for `protoss_5_vs_5`).

/// The known name closest to `name`, if one is close enough to be the intended one: equal
/// after lower-casing and dropping `_` and `-`, or within an edit distance of a third of its
/// length (at least 1) on those normalised forms. Ties go to the first candidate.
pub fn closest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let norm =
        |s: &str| s.chars().filter(|c| *c != '_' && *c != '-').collect::<String>().to_lowercase();
    let want = norm(name);
    let mut best: Option<(usize, &'a str)> = None;
    for c in candidates {
        let d = strsim::levenshtein(&want, &norm(c));
        if best.is_none_or(|(b, _)| d < b) {
            best = Some((d, c));
        }
    }
    let limit = (want.chars().count() / 3).max(1);
    best.filter(|&(d, _)| d <= limit).map(|(_, c)| c)
}

/// ` (did you mean `x`?)` for [`closest`], or nothing.
pub fn hint<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> String {
    closest(name, candidates).map_or_else(String::new, |c| format!(" (did you mean `{c}`?)"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_separators_and_small_typos_are_suggested_far_names_are_not() {
        let names = ["grdc", "mappo", "srmarl", "protoss_5_vs_5", "protoss_10_vs_10", "pp3"];
        let it = || names.iter().copied();
        assert_eq!(closest("GRDC", it()), Some("grdc"));
        assert_eq!(closest("sr_marl", it()), Some("srmarl"));
        assert_eq!(closest("sr-marl", it()), Some("srmarl"));
        assert_eq!(closest("protoss_5v5", it()), Some("protoss_5_vs_5"));
        assert_eq!(closest("protoss_10v10", it()), Some("protoss_10_vs_10"));
        assert_eq!(closest("mapo", it()), Some("mappo"));
        assert_eq!(closest("pp4", it()), Some("pp3"));
        assert_eq!(closest("qmix", it()), None);
        assert_eq!(closest("starcraft", it()), None);
        assert_eq!(hint("GRDC", it()), " (did you mean `grdc`?)");
        assert_eq!(hint("qmix", it()), "");
    }
}
