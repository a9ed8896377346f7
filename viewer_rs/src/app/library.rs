//! The library as the panel lists it: the server's motions, the name filter, and the
//! preview. At archive scale (10,000 entries) the panel draws only the rows in view
//! (`ScrollArea::show_rows`), and the filter's matches are computed once per change of
//! the filter or the list, never per frame.

use crate::model::Generation;
use crate::pb;

/// A library motion shown in the grid instead of the generation.
#[derive(Clone, Debug)]
pub struct Preview {
    pub motion_id: String,
    pub name: String,
    pub generation: Option<Generation>,
}

#[derive(Default)]
pub struct LibraryView {
    motions: Vec<pb::MotionInfo>,
    /// Each motion's name and id, lowercased once when the list arrives.
    haystacks: Vec<String>,
    /// The indices of the motions the filter matches, for `matched_for`.
    matched: Vec<usize>,
    matched_for: Option<String>,
    /// The latest preparation progress; None before the first answer.
    pub status: Option<pb::LibraryStatus>,
    /// False once the server said it has no GetLibraryStatus.
    pub status_supported: bool,
    pub preview: Option<Preview>,
    /// Uploads sent and not yet answered.
    pub uploading: usize,
    pub filter: String,
}

impl LibraryView {
    pub fn motions(&self) -> &[pb::MotionInfo] {
        &self.motions
    }

    pub fn set_motions(&mut self, motions: Vec<pb::MotionInfo>) {
        self.haystacks = motions
            .iter()
            .map(|m| format!("{}\n{}", m.name, m.id).to_lowercase())
            .collect();
        self.motions = motions;
        self.matched_for = None;
    }

    /// The rows to list (indices into the motions) and the motions.
    pub fn rows(&mut self) -> (&[usize], &[pb::MotionInfo]) {
        self.matching();
        (&self.matched, &self.motions)
    }

    /// The motions the filter matches (by name or id, any case), in library order.
    pub fn matching(&mut self) -> &[usize] {
        if self.matched_for.as_deref() != Some(self.filter.as_str()) {
            let needle = self.filter.to_lowercase();
            self.matched = (0..self.motions.len())
                .filter(|&i| needle.is_empty() || self.haystacks[i].contains(&needle))
                .collect();
            self.matched_for = Some(self.filter.clone());
        }
        &self.matched
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motion(id: &str, name: &str) -> pb::MotionInfo {
        pb::MotionInfo {
            id: id.into(),
            name: name.into(),
            ..Default::default()
        }
    }

    #[test]
    fn the_filter_matches_names_and_ids_and_follows_changes() {
        let mut lib = LibraryView::default();
        lib.set_motions(vec![
            motion("cmu/02_01", "Walk"),
            motion("fair/run", "jog"),
            motion("upload/x", "walk back"),
        ]);
        assert_eq!(lib.matching(), [0, 1, 2]);
        lib.filter = "WALK".into();
        assert_eq!(lib.matching(), [0, 2]);
        lib.filter = "fair".into();
        assert_eq!(lib.matching(), [1]);
        lib.set_motions(vec![motion("fair/a", "a"), motion("cmu/b", "b")]);
        assert_eq!(lib.matching(), [0], "a new list is filtered again");
    }
}
