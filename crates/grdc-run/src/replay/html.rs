//! The self-contained replay page: inline CSS and JavaScript, the episode embedded as JSON,
//! no network access.
//!
//! The page draws every frame once on load (a self-check) and then shows the first; it
//! records the number of frames drawn in `<body data-frames-rendered>` and the number of
//! script errors in `<body data-errors>`, so a headless browser can verify it.

use std::path::Path;

use super::{ReplayEpisode, ReplayError};

/// The page template; `__REPLAY_DATA__` is replaced by the episode JSON.
const TEMPLATE: &str = include_str!("page.html");
const MARKER: &str = "__REPLAY_DATA__";

/// The episode as JSON that is safe inside a `<script>` element: every `<` (which only
/// occurs inside JSON strings) becomes the escape `\u003c`, so no `</script>` can appear.
fn embedded_json(ep: &ReplayEpisode) -> String {
    let json = serde_json::to_string(ep).expect("a replay episode serialises");
    json.replace('<', "\\u003c")
}

/// The HTML page animating `ep`.
pub fn replay_html(ep: &ReplayEpisode) -> String {
    let (head, tail) = TEMPLATE.split_once(MARKER).expect("the template has its data marker");
    let data = embedded_json(ep);
    let mut page = String::with_capacity(head.len() + data.len() + tail.len());
    page.push_str(head);
    page.push_str(&data);
    page.push_str(tail);
    page
}

/// Validate `ep` and write its page to `path` atomically (the parent directory is created).
pub fn write_replay_html(ep: &ReplayEpisode, path: &Path) -> Result<(), ReplayError> {
    ep.validate().map_err(|message| ReplayError::Invalid { path: path.to_path_buf(), message })?;
    super::write_output(path, replay_html(ep).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{RecordActor, record_episode};

    #[test]
    fn page_embeds_the_episode_without_breaking_the_script() {
        let mut env =
            grdc_envs::make("cn", &toml::Table::new(), 1, 2, grdc_envs::rng::domain::EVAL_ENV)
                .unwrap();
        let mut ep = record_episode(env.as_mut(), RecordActor::Scripted("random"), 0, 2).unwrap();
        ep.policy = "x</script><b>".into();
        let page = replay_html(&ep);
        assert!(!page.contains(MARKER));
        assert!(!page.contains("x</script>"));
        assert!(!page.contains("http://") && !page.contains("https://"), "no network");
        let start = page.find("type=\"application/json\">").unwrap() + 24;
        let end = start + page[start..].find("</script>").unwrap();
        let back: ReplayEpisode = serde_json::from_str(&page[start..end]).unwrap();
        assert_eq!(back, ep);
    }
}
