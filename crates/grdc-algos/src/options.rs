//! Range checks of configuration options, with errors that name the option and its value.
//!
//! Every `validate` of a configuration section ([`crate::PpoConfig`], [`crate::ModelConfig`],
//! [`crate::grdc::GrdcConfig`]) reports the first option outside its range as an
//! [`OptionError`] (`ppo.lr: -1 must be a finite number ≥ 0`); nothing is clamped.

/// An option outside its range: `section.key: message`, where the message names the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {message}", self.path())]
pub struct OptionError {
    /// The configuration section (`ppo`, `model`, `grdc`, …; empty for a top-level option).
    pub section: &'static str,
    /// The option inside the section.
    pub key: &'static str,
    /// What is wrong, with the value.
    pub message: String,
}

impl OptionError {
    /// The dotted path of the option (`ppo.lr`; `total_steps` at the top level).
    pub fn path(&self) -> String {
        if self.section.is_empty() {
            self.key.to_string()
        } else {
            format!("{}.{}", self.section, self.key)
        }
    }
}

/// The checks of one configuration section.
#[derive(Debug, Clone, Copy)]
pub struct Section(pub &'static str);

impl Section {
    /// An error for `key` of this section.
    pub fn error(self, key: &'static str, message: String) -> OptionError {
        OptionError { section: self.0, key, message }
    }

    /// A count that must be at least 1.
    pub fn at_least_one(self, key: &'static str, v: u64) -> Result<(), OptionError> {
        if v == 0 { Err(self.error(key, "0 must be at least 1".into())) } else { Ok(()) }
    }

    /// A count in `1..=max`: an upper bound far above any sensible value turns a typo that
    /// would abort on an impossible allocation into an error naming the key.
    pub fn count(self, key: &'static str, v: u64, max: u64) -> Result<(), OptionError> {
        self.at_least_one(key, v)?;
        if v > max {
            return Err(self.error(key, format!("{v} is above the largest value, {max}")));
        }
        Ok(())
    }

    /// A finite number `> 0`.
    pub fn positive(self, key: &'static str, v: f32) -> Result<(), OptionError> {
        if v > 0.0 && v.is_finite() {
            Ok(())
        } else {
            Err(self.error(key, format!("{v} must be a finite number > 0")))
        }
    }

    /// A finite number `≥ 0`.
    pub fn non_negative(self, key: &'static str, v: f32) -> Result<(), OptionError> {
        if v >= 0.0 && v.is_finite() {
            Ok(())
        } else {
            Err(self.error(key, format!("{v} must be a finite number ≥ 0")))
        }
    }

    /// A number in `(lo, hi]` (`open_lo`) or `[lo, hi]`.
    pub fn within(
        self,
        key: &'static str,
        v: f32,
        (lo, hi): (f32, f32),
        open_lo: bool,
    ) -> Result<(), OptionError> {
        let above = if open_lo { v > lo } else { v >= lo };
        if above && v <= hi {
            Ok(())
        } else {
            let left = if open_lo { '(' } else { '[' };
            Err(self.error(key, format!("{v} must be in {left}{lo}, {hi}]")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_reject_the_edges_they_name() {
        let s = Section("ppo");
        assert!(s.at_least_one("epochs", 1).is_ok());
        assert_eq!(
            s.at_least_one("epochs", 0).unwrap_err().to_string(),
            "ppo.epochs: 0 must be at least 1"
        );
        assert!(s.positive("clip", 0.2).is_ok());
        for v in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            assert!(s.positive("clip", v).is_err(), "{v}");
        }
        assert!(s.non_negative("lr", 0.0).is_ok());
        let e = s.non_negative("lr", -1.0).unwrap_err();
        assert_eq!(
            (e.path(), e.message.as_str()),
            ("ppo.lr".into(), "-1 must be a finite number ≥ 0")
        );
        assert!(s.non_negative("lr", f32::NAN).is_err());
        assert!(s.within("gamma", 1.0, (0.0, 1.0), true).is_ok());
        assert_eq!(
            s.within("gamma", 0.0, (0.0, 1.0), true).unwrap_err().message,
            "0 must be in (0, 1]"
        );
        assert!(s.within("gae_lambda", 0.0, (0.0, 1.0), false).is_ok());
        assert!(s.within("gae_lambda", 1.5, (0.0, 1.0), false).is_err());
        assert!(s.within("gae_lambda", f32::NAN, (0.0, 1.0), false).is_err());
        let top = Section("").at_least_one("total_steps", 0).unwrap_err();
        assert_eq!(top.to_string(), "total_steps: 0 must be at least 1");
    }
}
