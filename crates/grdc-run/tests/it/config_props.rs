//! Property tests of configuration layering.

use grdc_run::config::{format_set, merge_tables, parse_set};
use proptest::prelude::*;

/// Scalars only (keys starting with `v`), so that a key always has the same kind.
fn scalar() -> impl Strategy<Value = toml::Value> {
    prop_oneof![
        any::<i64>().prop_map(toml::Value::Integer),
        any::<bool>().prop_map(toml::Value::Boolean),
        (-1e9f64..1e9).prop_map(toml::Value::Float),
        "[a-z0-9 _.=\"'-]{0,12}".prop_map(toml::Value::String),
        prop::collection::vec(any::<i32>().prop_map(|i| toml::Value::Integer(i.into())), 0..3)
            .prop_map(toml::Value::Array),
    ]
}

/// Tables whose keys `t*` are tables and `v*` scalars.
fn table(depth: u32) -> BoxedStrategy<toml::Table> {
    let leaves = prop::collection::btree_map("v[0-3]", scalar(), 0..4);
    if depth == 0 {
        return leaves.prop_map(|m| m.into_iter().collect()).boxed();
    }
    (leaves, prop::collection::btree_map("t[0-2]", table(depth - 1), 0..3))
        .prop_map(|(l, t)| {
            let mut out: toml::Table = l.into_iter().collect();
            for (k, v) in t {
                out.insert(k, toml::Value::Table(v));
            }
            out
        })
        .boxed()
}

fn merged(a: &toml::Table, b: &toml::Table) -> toml::Table {
    let mut m = a.clone();
    merge_tables(&mut m, b);
    m
}

proptest! {
    #[test]
    fn merge_is_idempotent_with_identity(a in table(2)) {
        prop_assert_eq!(&merged(&a, &a), &a);
        prop_assert_eq!(&merged(&a, &toml::Table::new()), &a);
        prop_assert_eq!(&merged(&toml::Table::new(), &a), &a);
    }

    #[test]
    fn merge_is_associative_for_consistent_kinds(a in table(2), b in table(2), c in table(2)) {
        prop_assert_eq!(merged(&merged(&a, &b), &c), merged(&a, &merged(&b, &c)));
    }

    #[test]
    fn later_layer_wins_on_every_leaf(a in table(2), b in table(2)) {
        let m = merged(&a, &b);
        // (An empty table adds nothing, so `flatten`'s empty-table leaves are skipped.)
        for (k, v) in grdc_run::config::flatten(&b).into_iter().filter(|(_, v)| !v.is_table()) {
            let mut t = &m;
            for part in &k[..k.len() - 1] {
                t = t[part].as_table().unwrap();
            }
            prop_assert_eq!(&t[&k[k.len() - 1]], &v);
        }
    }

    #[test]
    fn set_round_trips(key in prop::collection::vec("[a-z_][a-z0-9_-]{0,6}", 1..4), v in scalar()) {
        let arg = format_set(&key, &v);
        let (k2, v2) = parse_set(&arg).unwrap();
        prop_assert_eq!(k2, key);
        prop_assert_eq!(v2, v);
    }
}
