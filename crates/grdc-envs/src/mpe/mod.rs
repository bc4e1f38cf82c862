//! Placeholder module, filled by the mpe implementation.

use crate::registry::EnvEntry;

/// The registered presets of this family.
pub fn entries() -> Vec<EnvEntry> {
    Vec::new()
}
