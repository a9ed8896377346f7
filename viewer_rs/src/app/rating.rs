//! How a session is rated, in one place: scores on a scale (generate, edit) or the
//! levels bad / normal / good (retrieve), and what the ratings so far pick out.

use super::EngineKind;
use crate::pb;

/// A session's rating scale. Everything that differs between scores and levels asks
/// this, not the engine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RatingScale {
    /// generate / edit: one score per candidate in `min..=max`; 0 in the viewer means
    /// not rated, sent as the middle.
    Scores { min: u32, max: u32 },
    /// retrieve: one level per candidate; not rated is normal.
    Levels,
}

impl RatingScale {
    /// The scale of `state` (1..5 when there is no session or it does not say).
    pub fn of(state: Option<&pb::SessionState>) -> Self {
        match state {
            Some(s) if EngineKind::from_pb(s.engine) == EngineKind::Retrieve => Self::Levels,
            Some(s) => {
                let min = s.min_score.max(1);
                Self::Scores {
                    min,
                    max: s.max_score.max(min),
                }
            }
            None => Self::Scores { min: 1, max: 5 },
        }
    }

    /// The score an unrated candidate is sent as (the middle of the scale).
    pub fn middle(self) -> u32 {
        match self {
            Self::Scores { min, max } => (min + max) / 2,
            Self::Levels => 0,
        }
    }

    /// How to rate, for the transport bar.
    pub fn hint(self) -> &'static str {
        match self {
            Self::Levels => "left click = good, right click = bad, Enter = Evolve",
            Self::Scores { .. } => "keys 1-5 rate the cell under the mouse, Enter = Evolve",
        }
    }

    /// The ratings to send for `n` candidates: unrated scores as the middle, missing
    /// levels as normal. (scores, levels): one of them is empty.
    pub fn ratings(self, scores: &[u32], levels: &[pb::Level], n: usize) -> (Vec<u32>, Vec<i32>) {
        match self {
            Self::Levels => {
                let mut l: Vec<i32> = levels.iter().map(|l| *l as i32).collect();
                l.resize(n, pb::Level::Normal as i32);
                (Vec::new(), l)
            }
            Self::Scores { min, max } => {
                let mid = self.middle();
                let mut s: Vec<u32> = scores
                    .iter()
                    .map(|&s| if s == 0 { mid } else { s.clamp(min, max) })
                    .collect();
                s.resize(n, mid);
                (s, Vec::new())
            }
        }
    }
}

/// The best-rated candidate of a session: the highest score above the middle of the
/// scale (retrieve: a good one), the newest generation on a tie, the first candidate
/// within one. None while nothing stands out.
pub fn best_rated(state: &pb::SessionState) -> Option<(u32, u32, u32)> {
    let scale = RatingScale::of(Some(state));
    let mid = scale.middle();
    let mut best: Option<(u32, u32, u32)> = None;
    let mut gens: Vec<&pb::GenerationInfo> = state.generations.iter().filter(|g| g.rated).collect();
    gens.sort_by_key(|g| g.generation_id);
    for g in gens {
        let top = match scale {
            RatingScale::Levels => g
                .levels
                .iter()
                .position(|l| *l == pb::Level::Good as i32)
                .map(|i| (i as u32, 1)),
            RatingScale::Scores { .. } => g
                .scores
                .iter()
                .copied()
                .enumerate()
                .filter(|(_, s)| *s > mid)
                .fold(None, |acc: Option<(u32, u32)>, (i, s)| match acc {
                    Some((_, b)) if b >= s => acc,
                    _ => Some((i as u32, s)),
                }),
        };
        if let Some((i, s)) = top
            && best.is_none_or(|(_, _, b)| s >= b)
        {
            best = Some((g.generation_id, i, s));
        }
    }
    best
}

/// retrieve: how many results the session's rated generations marked good.
pub fn good_so_far(state: &pb::SessionState) -> usize {
    state
        .generations
        .iter()
        .filter(|g| g.rated)
        .flat_map(|g| &g.levels)
        .filter(|l| **l == pb::Level::Good as i32)
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rated(id: u32, scores: &[u32]) -> pb::GenerationInfo {
        pb::GenerationInfo {
            generation_id: id,
            rated: true,
            scores: scores.to_vec(),
            candidate_count: scores.len() as u32,
            ..Default::default()
        }
    }

    #[test]
    fn best_is_the_highest_score_newest_on_a_tie() {
        let mut st = pb::SessionState {
            engine: pb::Engine::Generate as i32,
            min_score: 1,
            max_score: 5,
            generations: vec![rated(0, &[3, 3, 3])],
            ..Default::default()
        };
        assert_eq!(best_rated(&st), None, "nothing above the middle");
        st.generations = vec![rated(0, &[3, 5, 4]), rated(1, &[4, 3, 3])];
        assert_eq!(best_rated(&st), Some((0, 1, 5)));
        st.generations.push(rated(2, &[2, 5, 5]));
        assert_eq!(best_rated(&st), Some((2, 1, 5)));
        st.generations.push(pb::GenerationInfo {
            generation_id: 3,
            ..Default::default()
        });
        assert_eq!(
            best_rated(&st),
            Some((2, 1, 5)),
            "unrated ones do not count"
        );
    }

    #[test]
    fn best_in_retrieve_is_the_newest_good_one() {
        let g = |id, levels: Vec<pb::Level>| pb::GenerationInfo {
            generation_id: id,
            rated: true,
            levels: levels.into_iter().map(|l| l as i32).collect(),
            ..Default::default()
        };
        let st = pb::SessionState {
            engine: pb::Engine::Retrieve as i32,
            generations: vec![
                g(0, vec![pb::Level::Normal, pb::Level::Good]),
                g(1, vec![pb::Level::Bad, pb::Level::Normal, pb::Level::Good]),
            ],
            ..Default::default()
        };
        assert_eq!(best_rated(&st), Some((1, 2, 1)));
    }

    #[test]
    fn unrated_scores_go_as_the_middle_and_levels_as_normal() {
        let scores = RatingScale::Scores { min: 1, max: 5 };
        assert_eq!(
            scores.ratings(&[5, 0, 9], &[], 4),
            (vec![5, 3, 5, 3], vec![])
        );
        let levels = RatingScale::Levels;
        assert_eq!(
            levels.ratings(&[], &[pb::Level::Good], 3),
            (vec![], vec![pb::Level::Good as i32, 0, 0])
        );
        assert_eq!(RatingScale::of(None), scores);
        let st = pb::SessionState {
            engine: pb::Engine::Retrieve as i32,
            ..Default::default()
        };
        assert_eq!(RatingScale::of(Some(&st)), levels);
    }

    #[test]
    fn good_so_far_counts_the_rated_generations_good_levels() {
        let g = |id, rated, levels: &[pb::Level]| pb::GenerationInfo {
            generation_id: id,
            rated,
            levels: levels.iter().map(|l| *l as i32).collect(),
            ..Default::default()
        };
        let st = pb::SessionState {
            engine: pb::Engine::Retrieve as i32,
            generations: vec![
                g(0, true, &[pb::Level::Good, pb::Level::Bad, pb::Level::Good]),
                g(1, true, &[pb::Level::Normal, pb::Level::Good]),
                g(2, false, &[pb::Level::Good]),
            ],
            ..Default::default()
        };
        assert_eq!(good_so_far(&st), 3);
    }
}
