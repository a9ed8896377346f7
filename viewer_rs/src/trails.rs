//! Motion trails: which joints to trace (root, hands, feet) and their paths over a
//! candidate's loop. Pure functions of the skeleton and the frames.
//!
//! Hands and feet are found from the joint tree alone, so any skeleton works whatever
//! its joint names: they are the limb ends, the deepest leaves of the tree, taken so
//! that no two share a limb (two fingers of one hand branch off a few bones above
//! their tips; two hands branch at the chest, far above). Of those, the two that are
//! lowest on average over the motion are the feet.

use crate::model::Candidate;

/// What a traced joint is, for its colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Traced {
    Root,
    Hand,
    Foot,
}

/// Depth of each joint below the root (parents come before children).
fn depths(parents: &[i32]) -> Vec<u32> {
    let mut d = vec![0u32; parents.len()];
    for j in 0..parents.len() {
        if parents[j] >= 0 {
            d[j] = d[parents[j] as usize] + 1;
        }
    }
    d
}

/// Bones from `a` up to the nearest joint that is also an ancestor of `b`.
fn bones_to_branch(parents: &[i32], depth: &[u32], a: usize, b: usize) -> u32 {
    let (mut x, mut y) = (a as i32, b as i32);
    while x != y && x >= 0 && y >= 0 {
        if depth[x as usize] >= depth[y as usize] {
            x = parents[x as usize];
        } else {
            y = parents[y as usize];
        }
    }
    if x < 0 || y < 0 {
        return depth[a] + 1;
    }
    depth[a] - depth[x as usize]
}

/// Up to four limb ends: deepest leaves first, each at least `min_bones` below where
/// it branches off from every end already taken; the bar drops for small skeletons.
pub fn limb_ends(parents: &[i32]) -> Vec<usize> {
    let n = parents.len();
    let mut has_child = vec![false; n];
    for &p in parents {
        if p >= 0 {
            has_child[p as usize] = true;
        }
    }
    let depth = depths(parents);
    let mut leaves: Vec<usize> = (1..n).filter(|&j| !has_child[j]).collect();
    leaves.sort_by_key(|&j| (std::cmp::Reverse(depth[j]), j));
    let want = leaves.len().min(4);
    let mut chosen = Vec::new();
    for min_bones in [4, 3, 2, 1] {
        chosen.clear();
        for &l in &leaves {
            if chosen.len() == want {
                break;
            }
            if chosen
                .iter()
                .all(|&c| bones_to_branch(parents, &depth, l, c) >= min_bones)
            {
                chosen.push(l);
            }
        }
        if chosen.len() == want {
            break;
        }
    }
    chosen
}

/// The joints to trace and what each is: the root, then hands and feet.
pub fn traced_joints(c: &Candidate) -> Vec<(usize, Traced)> {
    if c.num_joints() == 0 {
        return Vec::new();
    }
    let ends = limb_ends(&c.parents);
    let mean_y = |j: usize| -> f32 {
        let nj = c.num_joints();
        let frames = c.frames_received as usize;
        if frames == 0 {
            return 0.0;
        }
        let step = (frames / 32).max(1);
        let (mut sum, mut k) = (0.0, 0);
        for f in (0..frames).step_by(step) {
            sum += c.positions[(f * nj + j) * 3 + 1];
            k += 1;
        }
        sum / k as f32
    };
    let mut by_height: Vec<(usize, f32)> = ends.iter().map(|&j| (j, mean_y(j))).collect();
    by_height.sort_by(|a, b| a.1.total_cmp(&b.1));
    let feet = if by_height.len() >= 4 {
        2
    } else {
        by_height.len() / 2
    };
    let mut out = vec![(0, Traced::Root)];
    for (k, (j, _)) in by_height.into_iter().enumerate() {
        out.push((j, if k < feet { Traced::Foot } else { Traced::Hand }));
    }
    out
}

/// The path of joint `j` over the frames received so far, at most `max_points` points
/// (every k-th frame, and the last).
pub fn path(c: &Candidate, j: usize, max_points: usize) -> Vec<[f32; 3]> {
    let nj = c.num_joints();
    let frames = c.frames_received as usize;
    if frames == 0 || j >= nj || max_points < 2 {
        return Vec::new();
    }
    let step = frames.div_ceil(max_points - 1).max(1);
    let mut out: Vec<[f32; 3]> = (0..frames)
        .step_by(step)
        .map(|f| {
            let p = &c.positions[(f * nj + j) * 3..(f * nj + j) * 3 + 3];
            [p[0], p[1], p[2]]
        })
        .collect();
    if !(frames - 1).is_multiple_of(step) {
        let f = frames - 1;
        let p = &c.positions[(f * nj + j) * 3..(f * nj + j) * 3 + 3];
        out.push([p[0], p[1], p[2]]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CMU-like tree: hips -> 2 legs (4 bones + toe) and a spine to a chest with a
    /// neck/head and two arms ending in hands with two fingers each.
    fn cmu_like() -> Vec<i32> {
        let mut p = vec![-1]; // 0 hips
        let chain = |p: &mut Vec<i32>, from: i32, len: usize| -> i32 {
            let mut at = from;
            for _ in 0..len {
                p.push(at);
                at = p.len() as i32 - 1;
            }
            at
        };
        let lfoot = chain(&mut p, 0, 5); // 1..5
        let rfoot = chain(&mut p, 0, 5); // 6..10
        let chest = chain(&mut p, 0, 3); // 11..13
        let head = chain(&mut p, chest, 3);
        let lhand = chain(&mut p, chest, 4);
        let lf1 = chain(&mut p, lhand, 2);
        let lf2 = chain(&mut p, lhand, 1);
        let rhand = chain(&mut p, chest, 4);
        let rf1 = chain(&mut p, rhand, 2);
        let rf2 = chain(&mut p, rhand, 1);
        let _ = (lfoot, rfoot, head, lf1, lf2, rf1, rf2);
        p
    }

    #[test]
    fn limb_ends_are_two_hands_and_two_feet() {
        let p = cmu_like();
        let ends = limb_ends(&p);
        assert_eq!(ends.len(), 4, "{ends:?}");
        // One finger tip of each hand (the deeper one), and each toe.
        let has_child = |j: usize| p.contains(&(j as i32));
        assert!(ends.iter().all(|&j| !has_child(j)));
        assert!(ends.contains(&5) && ends.contains(&10), "{ends:?}");
        let depth = depths(&p);
        let hands: Vec<usize> = ends.iter().copied().filter(|&j| j > 13).collect();
        assert_eq!(hands.len(), 2);
        assert!(hands.iter().all(|&h| depth[h] == 3 + 4 + 2), "{hands:?}");
    }

    #[test]
    fn tiny_skeletons_still_get_their_leaves() {
        // root with three one-bone legs.
        assert_eq!(limb_ends(&[-1, 0, 0, 0]).len(), 3);
        assert_eq!(limb_ends(&[-1]), Vec::<usize>::new());
    }

    #[test]
    fn paths_sample_the_loop_and_keep_the_last_frame() {
        let mut c = Candidate {
            parents: vec![-1],
            is_end_site: vec![false],
            frame_time: 0.1,
            num_frames: 10,
            ..Default::default()
        };
        c.positions = (0..10).flat_map(|f| [f as f32, 0.0, 0.0]).collect();
        c.frames_received = 10;
        let p = path(&c, 0, 4);
        assert_eq!(p.first(), Some(&[0.0, 0.0, 0.0]));
        assert_eq!(p.last(), Some(&[9.0, 0.0, 0.0]));
        assert!(p.len() <= 5, "{p:?}");
        assert_eq!(traced_joints(&c), vec![(0, Traced::Root)]);
    }
}
