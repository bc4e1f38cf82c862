//! Range checks of configuration options, with errors that name the option and its value.
//!
//! Every `validate` of a configuration section ([`crate::PpoConfig`], [`crate::ModelConfig`],
//! [`crate::grdc::GrdcConfig`]) reports the first option outside its range as an
//! [`OptionError`] (`ppo.lr: -1 must be a finite number ≥ 0`); nothing is clamped.

/// The largest layer width, head count or other network size option (`model.hidden`,
/// `grdc.prototypes`, `comm.key_dim`, …): far above any sensible value, so that a typo is an
/// error naming the key rather than an abort on an impossible allocation.
pub const MAX_SIZE: u64 = 1 << 14;

/// The smallest temperature of a (Gumbel-)softmax (`grdc.tau`, `g2anet.tau`,
/// `tgcnet.tau`): dividing logits by a smaller one overflows `f32` and the update diverges.
pub const MIN_TEMPERATURE: f32 = 1e-6;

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

    /// A network size in `1..=`[`MAX_SIZE`].
    pub fn size(self, key: &'static str, v: usize) -> Result<(), OptionError> {
        self.count(key, v as u64, MAX_SIZE)
    }

    /// A softmax temperature: a finite number `≥` [`MIN_TEMPERATURE`].
    pub fn temperature(self, key: &'static str, v: f32) -> Result<(), OptionError> {
        if v >= MIN_TEMPERATURE && v.is_finite() {
            Ok(())
        } else {
            let message = format!(
                "{v} must be a finite number ≥ {MIN_TEMPERATURE:e} (logits divided by a smaller \
                 temperature overflow)"
            );
            Err(self.error(key, message))
        }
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

    /// Every network size of every algorithm section is refused above [`MAX_SIZE`] (a size
    /// of 10⁹ would abort on its allocation), and every softmax temperature below
    /// [`MIN_TEMPERATURE`] (logits divided by 10⁻³⁸ overflow to `inf`).
    #[test]
    fn sizes_have_an_upper_bound_and_temperatures_a_floor() {
        use crate::comm::CommConfig;
        use crate::g2anet::G2aConfig;
        use crate::grdc::GrdcConfig;
        use crate::masia::MasiaConfig;
        use crate::rode::RodeConfig;
        use crate::roma::RomaConfig;
        use crate::t2mac::T2macConfig;
        use crate::tgcnet::TgcConfig;
        let big = MAX_SIZE as usize + 1;
        let refused = |r: Result<(), OptionError>| r.map_err(|e| e.path()).unwrap_err();
        let grdc = GrdcConfig { prototypes: big, min_roles: 1, ..GrdcConfig::default() };
        let sizes = [
            (
                refused(crate::ModelConfig { hidden: big, ..Default::default() }.validate()),
                "model.hidden",
            ),
            (refused(grdc.validate()), "grdc.prototypes"),
            (refused(CommConfig { passes: big, ..Default::default() }.validate()), "comm.passes"),
            (refused(CommConfig { key_dim: big, ..Default::default() }.validate()), "comm.key_dim"),
            (refused(CommConfig { heads: big, ..Default::default() }.validate()), "comm.heads"),
            (
                refused(G2aConfig { attention_dim: big, ..Default::default() }.validate()),
                "g2anet.attention_dim",
            ),
            (
                refused(MasiaConfig { attn_dim: big, ..Default::default() }.validate()),
                "masia.attn_dim",
            ),
            (
                refused(MasiaConfig { encoder_hidden: big, ..Default::default() }.validate()),
                "masia.encoder_hidden",
            ),
            (
                refused(MasiaConfig { latent_dim: big, ..Default::default() }.validate()),
                "masia.latent_dim",
            ),
            (
                refused(MasiaConfig { ob_embed: big, ..Default::default() }.validate()),
                "masia.ob_embed",
            ),
            (
                refused(MasiaConfig { action_embed: big, ..Default::default() }.validate()),
                "masia.action_embed",
            ),
            (
                refused(MasiaConfig { model_hidden: big, ..Default::default() }.validate()),
                "masia.model_hidden",
            ),
            (
                refused(MasiaConfig { spr_dim: big, ..Default::default() }.validate()),
                "masia.spr_dim",
            ),
            (
                refused(TgcConfig { graph_heads: big, ..Default::default() }.validate()),
                "tgcnet.graph_heads",
            ),
            (
                refused(TgcConfig { graph_dim: big, ..Default::default() }.validate()),
                "tgcnet.graph_dim",
            ),
            (refused(TgcConfig { blocks: big, ..Default::default() }.validate()), "tgcnet.blocks"),
            (
                refused(TgcConfig { block_heads: big, ..Default::default() }.validate()),
                "tgcnet.block_heads",
            ),
            (
                refused(TgcConfig { head_dim: big, ..Default::default() }.validate()),
                "tgcnet.head_dim",
            ),
            (
                refused(TgcConfig { coarsen_dim: big, ..Default::default() }.validate()),
                "tgcnet.coarsen_dim",
            ),
            (
                refused(T2macConfig { key_dim: big, ..Default::default() }.validate()),
                "t2mac.key_dim",
            ),
            (
                refused(T2macConfig { selector_hidden: big, ..Default::default() }.validate()),
                "t2mac.selector_hidden",
            ),
            (
                refused(RodeConfig { action_latent_dim: big, ..Default::default() }.validate()),
                "rode.action_latent_dim",
            ),
            (
                refused(RodeConfig { state_latent_dim: big, ..Default::default() }.validate()),
                "rode.state_latent_dim",
            ),
            (
                refused(RomaConfig { latent_dim: big, ..Default::default() }.validate()),
                "roma.latent_dim",
            ),
            (
                refused(RomaConfig { role_hidden: big, ..Default::default() }.validate()),
                "roma.role_hidden",
            ),
        ];
        for (got, want) in sizes {
            assert_eq!(got, want);
        }
        let at_max = GrdcConfig { prototypes: MAX_SIZE as usize, ..GrdcConfig::default() };
        assert_eq!(at_max.validate(), Ok(()));
        let tiny = 1e-38;
        let temperatures = [
            (refused(GrdcConfig { tau: tiny, ..Default::default() }.validate()), "grdc.tau"),
            (refused(G2aConfig { tau: tiny, ..Default::default() }.validate()), "g2anet.tau"),
            (refused(TgcConfig { tau: tiny, ..Default::default() }.validate()), "tgcnet.tau"),
        ];
        for (got, want) in temperatures {
            assert_eq!(got, want);
        }
        let e = GrdcConfig { tau: tiny, ..Default::default() }.validate().unwrap_err();
        assert!(
            e.message.ends_with(
                "must be a finite number ≥ 1e-6 (logits divided by a smaller temperature overflow)"
            ),
            "{}",
            e.message
        );
        assert_eq!(GrdcConfig { tau: MIN_TEMPERATURE, ..Default::default() }.validate(), Ok(()));
    }
}
