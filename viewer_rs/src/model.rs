//! What the viewer knows about a generation: candidates as they stream in.
//!
//! Positions arrive as packed little-endian float32 (metres, Y up, frame-major), exactly
//! as the API fixes them; they are kept in that layout so sampling a pose is a slice.

use crate::pb;

/// One streamed candidate: its skeleton once, then frames as they arrive.
#[derive(Clone, Debug, Default)]
pub struct Candidate {
    pub parents: Vec<i32>,
    pub is_end_site: Vec<bool>,
    pub frame_time: f64,
    pub num_frames: u32,
    pub label: String,
    pub motion_id: String,
    /// [frame][joint][xyz], only the first `frames_received` frames are valid.
    pub positions: Vec<f32>,
    pub frames_received: u32,
    /// Lowest joint height seen so far: where the floor goes.
    pub floor_y: f32,
    /// Standing height of the skeleton (first frame), which sets the camera distance.
    pub height: f32,
    /// The root's only child, when the root has exactly one (a possible static
    /// reference root above the body).
    pub(crate) root_child: Option<usize>,
    /// The root's position in the first frame, and whether every frame since left it
    /// there.
    pub(crate) root_first: Option<[f32; 3]>,
    pub(crate) root_static: bool,
    /// The shortest and longest distance from the root to its only child so far.
    pub(crate) root_span: (f32, f32),
}

/// Raised when a stream message contradicts what came before it.
#[derive(Debug, PartialEq)]
pub struct StreamError(pub String);

impl std::fmt::Display for StreamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Candidate {
    pub fn from_header(h: &pb::CandidateHeader) -> Result<Self, StreamError> {
        let sk = h
            .skeleton
            .as_ref()
            .ok_or_else(|| StreamError("candidate header without a skeleton".into()))?;
        let n = sk.parents.len();
        if sk.joint_names.len() != n {
            return Err(StreamError(format!(
                "skeleton has {} joint names but {} parents",
                sk.joint_names.len(),
                n
            )));
        }
        for (j, &p) in sk.parents.iter().enumerate() {
            if p >= j as i32 || p < -1 {
                return Err(StreamError(format!(
                    "joint {j} has parent {p}: parents must come before their children"
                )));
            }
        }
        let mut is_end_site = sk.is_end_site.clone();
        is_end_site.resize(n, false);
        let frame_time = if h.frame_time > 0.0 {
            h.frame_time
        } else {
            1.0 / 30.0
        };
        let root_children: Vec<usize> = (0..n).filter(|&j| sk.parents[j] == 0).collect();
        let root_child = match (sk.parents.first(), root_children.as_slice()) {
            (Some(-1), [only]) => Some(*only),
            _ => None,
        };
        Ok(Self {
            parents: sk.parents.clone(),
            is_end_site,
            frame_time,
            num_frames: h.num_frames,
            label: h.label.clone(),
            motion_id: h.motion_id.clone(),
            positions: Vec::with_capacity(h.num_frames as usize * n * 3),
            frames_received: 0,
            floor_y: f32::INFINITY,
            height: 0.0,
            root_child,
            root_first: None,
            root_static: true,
            root_span: (f32::INFINITY, 0.0),
        })
    }

    /// True when the root is a static reference joint above the body (a `joint_Root`
    /// left at the world origin while the actor walks away): it never moves, has one
    /// child, and the "bone" to that child stretches (real bones are rigid) or starts at
    /// the origin itself. Such a root is not drawn, nor its bone, and the cell's camera
    /// follows its child: no line to the origin, whatever the server sends.
    pub fn reference_root(&self) -> bool {
        let Some(first) = self.root_first else {
            return false;
        };
        let at_origin = first.iter().all(|v| v.abs() < 1e-6);
        let stretches = self.root_span.1 - self.root_span.0 > 0.01;
        self.root_child.is_some() && self.root_static && (stretches || at_origin)
    }

    /// The joint the body hangs from: the root, or its child under a reference root.
    pub fn body_root(&self) -> usize {
        match self.root_child {
            Some(c) if self.reference_root() => c,
            _ => 0,
        }
    }

    /// Tracks the root's facts over the frames from `start` (a float index).
    fn track_root(&mut self, start: usize) {
        let (nj, Some(child)) = (self.num_joints(), self.root_child) else {
            return;
        };
        for f in self.positions[start..].chunks_exact(nj * 3) {
            let root = [f[0], f[1], f[2]];
            let c = &f[child * 3..child * 3 + 3];
            let first = *self.root_first.get_or_insert(root);
            if root.iter().zip(first).any(|(a, b)| (a - b).abs() > 1e-4) {
                self.root_static = false;
            }
            let d =
                ((c[0] - root[0]).powi(2) + (c[1] - root[1]).powi(2) + (c[2] - root[2]).powi(2))
                    .sqrt();
            self.root_span = (self.root_span.0.min(d), self.root_span.1.max(d));
        }
    }

    pub fn num_joints(&self) -> usize {
        self.parents.len()
    }

    /// Seconds the candidate lasts once complete.
    pub fn duration(&self) -> f64 {
        self.num_frames.max(1) as f64 * self.frame_time
    }

    /// Appends a chunk; chunks must come in order and match the skeleton.
    pub fn push_frames(&mut self, c: &pb::FrameChunk) -> Result<(), StreamError> {
        let nj = self.num_joints();
        if c.num_joints as usize != nj {
            return Err(StreamError(format!(
                "frame chunk has {} joints, the skeleton {}",
                c.num_joints, nj
            )));
        }
        if c.first_frame != self.frames_received {
            return Err(StreamError(format!(
                "frame chunk starts at frame {}, expected {}",
                c.first_frame, self.frames_received
            )));
        }
        let floats = c.num_frames as usize * nj * 3;
        let start = self.positions.len();
        if !c.positions_int16.is_empty() {
            decode_int16(c, floats, &mut self.positions)?;
        } else {
            if c.positions.len() != floats * 4 {
                return Err(StreamError(format!(
                    "frame chunk of {} frames x {} joints has {} bytes, expected {}",
                    c.num_frames,
                    nj,
                    c.positions.len(),
                    floats * 4
                )));
            }
            self.positions.extend(
                c.positions
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            );
        }
        for p in self.positions[start..].chunks_exact(3) {
            self.floor_y = self.floor_y.min(p[1]);
        }
        self.track_root(start);
        if self.frames_received == 0 && nj > 0 {
            let first = &self.positions[..nj * 3];
            let (lo, hi) = first
                .chunks_exact(3)
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p[1]), hi.max(p[1]))
                });
            self.height = (hi - lo).max(0.3);
        }
        self.frames_received += c.num_frames;
        Ok(())
    }

    /// The pose at `t` seconds, linearly interpolated between received frames; past the
    /// end (or past what has arrived) it holds the last pose. None before any frame.
    pub fn pose_at(&self, t: f64, out: &mut Vec<[f32; 3]>) -> bool {
        out.clear();
        let nj = self.num_joints();
        if self.frames_received == 0 || nj == 0 {
            return false;
        }
        let last = (self.frames_received - 1) as f64;
        let f = (t.max(0.0) / self.frame_time).min(last);
        let i0 = f.floor() as usize;
        let i1 = (i0 + 1).min(last as usize);
        let a = (f - i0 as f64) as f32;
        let p0 = &self.positions[i0 * nj * 3..(i0 + 1) * nj * 3];
        let p1 = &self.positions[i1 * nj * 3..(i1 + 1) * nj * 3];
        out.extend(p0.chunks_exact(3).zip(p1.chunks_exact(3)).map(|(x, y)| {
            [
                x[0] + (y[0] - x[0]) * a,
                x[1] + (y[1] - x[1]) * a,
                x[2] + (y[2] - x[2]) * a,
            ]
        }));
        true
    }

    /// Horizontal root position at `t`, for the cell's camera to follow.
    pub fn root_at(&self, t: f64) -> Option<[f32; 3]> {
        let nj = self.num_joints();
        if self.frames_received == 0 || nj == 0 {
            return None;
        }
        let last = (self.frames_received - 1) as f64;
        let i = (t.max(0.0) / self.frame_time).min(last).round() as usize;
        let at = (i * nj + self.body_root()) * 3;
        let p = &self.positions[at..at + 3];
        Some([p[0], p[1], p[2]])
    }
}

/// The candidates of one generation, as far as they have arrived.
#[derive(Clone, Debug, Default)]
pub struct Generation {
    pub generation_id: u32,
    pub candidate_count: u32,
    pub candidates: Vec<Option<Candidate>>,
    pub complete: bool,
}

/// Appends a chunk's int16 positions as metres (`origin + value * scale`, the proto's
/// PositionEncoding.INT16).
fn decode_int16(c: &pb::FrameChunk, floats: usize, out: &mut Vec<f32>) -> Result<(), StreamError> {
    let scale_ok = c.scale.is_finite() && c.scale > 0.0;
    if c.positions_int16.len() != floats * 2 || c.origin.len() != 3 || !scale_ok {
        return Err(StreamError(format!(
            "int16 frame chunk of {} frames x {} joints has {} bytes, origin of {} values and \
             scale {}; expected {} bytes, 3 values and a positive scale",
            c.num_frames,
            c.num_joints,
            c.positions_int16.len(),
            c.origin.len(),
            c.scale,
            floats * 2
        )));
    }
    out.extend(c.positions_int16.chunks_exact(2).enumerate().map(|(i, b)| {
        (c.origin[i % 3] + f64::from(i16::from_le_bytes([b[0], b[1]])) * c.scale) as f32
    }));
    Ok(())
}

impl Generation {
    pub fn new(generation_id: u32) -> Self {
        Self {
            generation_id,
            ..Default::default()
        }
    }

    /// Applies one stream message.
    pub fn apply(&mut self, m: &pb::MotionChunk) -> Result<(), StreamError> {
        if m.generation_id != self.generation_id {
            return Err(StreamError(format!(
                "chunk of generation {} in the stream of generation {}",
                m.generation_id, self.generation_id
            )));
        }
        if m.candidate_index >= m.candidate_count {
            return Err(StreamError(format!(
                "candidate {} of {}",
                m.candidate_index, m.candidate_count
            )));
        }
        if self.candidates.len() < m.candidate_count as usize {
            self.candidates.resize(m.candidate_count as usize, None);
        }
        self.candidate_count = m.candidate_count;
        let slot = &mut self.candidates[m.candidate_index as usize];
        match &m.part {
            Some(pb::motion_chunk::Part::Header(h)) => *slot = Some(Candidate::from_header(h)?),
            Some(pb::motion_chunk::Part::Frames(f)) => match slot {
                Some(c) => c.push_frames(f)?,
                None => {
                    return Err(StreamError(format!(
                        "frames for candidate {} before its header",
                        m.candidate_index
                    )));
                }
            },
            None => {}
        }
        Ok(())
    }

    /// The loop length: the longest candidate's duration.
    pub fn duration(&self) -> f64 {
        self.candidates
            .iter()
            .flatten()
            .map(Candidate::duration)
            .fold(0.0, f64::max)
    }

    /// (frames received, frames announced) over all candidates, for the progress bar.
    pub fn progress(&self) -> (u64, u64) {
        let mut got = 0u64;
        let mut total = 0u64;
        for c in self.candidates.iter().flatten() {
            got += c.frames_received as u64;
            total += c.num_frames as u64;
        }
        (got, total)
    }

    pub fn has_frames(&self) -> bool {
        self.candidates
            .iter()
            .flatten()
            .any(|c| c.frames_received > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(nj: usize, frames: u32) -> pb::MotionChunk {
        pb::MotionChunk {
            candidate_index: 0,
            candidate_count: 2,
            generation_id: 3,
            part: Some(pb::motion_chunk::Part::Header(pb::CandidateHeader {
                skeleton: Some(pb::Skeleton {
                    joint_names: (0..nj).map(|j| format!("j{j}")).collect(),
                    parents: (0..nj as i32).map(|j| j - 1).collect(),
                    is_end_site: vec![false; nj],
                    rest_offsets: vec![0; nj * 12],
                }),
                frame_time: 0.5,
                num_frames: frames,
                ..Default::default()
            })),
        }
    }

    fn frames(first: u32, vals: &[f32], nj: u32) -> pb::MotionChunk {
        pb::MotionChunk {
            candidate_index: 0,
            candidate_count: 2,
            generation_id: 3,
            part: Some(pb::motion_chunk::Part::Frames(pb::FrameChunk {
                first_frame: first,
                num_frames: vals.len() as u32 / (nj * 3),
                num_joints: nj,
                positions: vals.iter().flat_map(|v| v.to_le_bytes()).collect(),
                ..Default::default()
            })),
        }
    }

    #[test]
    fn int16_chunks_decode_to_metres_and_bad_ones_are_refused() {
        let mut g = Generation::new(3);
        g.apply(&header(1, 2)).unwrap();
        let values: [i16; 6] = [0, 32767, -32767, 100, -100, 1];
        let chunk = |bytes: Vec<u8>, origin: Vec<f64>| pb::MotionChunk {
            candidate_index: 0,
            candidate_count: 2,
            generation_id: 3,
            part: Some(pb::motion_chunk::Part::Frames(pb::FrameChunk {
                first_frame: 0,
                num_frames: 2,
                num_joints: 1,
                positions_int16: bytes,
                origin,
                scale: 0.001,
                ..Default::default()
            })),
        };
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert!(
            g.apply(&chunk(bytes[..10].to_vec(), vec![1.0, 2.0, 3.0]))
                .is_err()
        );
        assert!(g.apply(&chunk(bytes.clone(), vec![1.0, 2.0])).is_err());
        g.apply(&chunk(bytes, vec![1.0, 2.0, 3.0])).unwrap();
        let c = g.candidates[0].as_ref().unwrap();
        let want = [1.0, 2.0 + 32.767, 3.0 - 32.767, 1.1, 1.9, 3.001];
        for (got, want) in c.positions.iter().zip(want) {
            assert!((f64::from(*got) - want).abs() < 1e-5, "{got} vs {want}");
        }
    }

    #[test]
    fn interpolates_and_holds_last_pose() {
        let mut g = Generation::new(3);
        g.apply(&header(1, 3)).unwrap();
        g.apply(&frames(0, &[0.0, 1.0, 0.0, 2.0, 1.0, 0.0], 1))
            .unwrap();
        let c = g.candidates[0].as_ref().unwrap();
        let mut pose = Vec::new();
        assert!(c.pose_at(0.25, &mut pose));
        assert_eq!(pose, vec![[1.0, 1.0, 0.0]]);
        // Only two of three frames have arrived: hold the last one.
        assert!(c.pose_at(10.0, &mut pose));
        assert_eq!(pose, vec![[2.0, 1.0, 0.0]]);
        assert_eq!(g.progress(), (2, 3));
        assert!((g.duration() - 1.5).abs() < 1e-9);
    }

    #[test]
    fn rejects_out_of_order_and_mismatched_chunks() {
        let mut g = Generation::new(3);
        g.apply(&header(2, 3)).unwrap();
        let err = g.apply(&frames(1, &[0.0; 6], 2)).unwrap_err();
        assert!(err.0.contains("expected 0"), "{}", err.0);
        let err = g.apply(&frames(0, &[0.0; 3], 1)).unwrap_err();
        assert!(err.0.contains("joints"), "{}", err.0);
        let mut bad = frames(0, &[0.0; 6], 2);
        bad.generation_id = 9;
        assert!(g.apply(&bad).is_err());
    }

    #[test]
    fn frames_before_header_are_an_error() {
        let mut g = Generation::new(3);
        assert!(g.apply(&frames(0, &[0.0; 3], 1)).is_err());
    }

    /// The one candidate of a generation of three joints in a chain over two frames
    /// (`positions`: frame by frame, joint by joint, x y z).
    fn chain_of_three(positions: &[f32; 18]) -> Candidate {
        let mut g = Generation::new(3);
        g.apply(&header(3, 2)).unwrap();
        g.apply(&frames(0, positions, 3)).unwrap();
        g.candidates[0].take().unwrap()
    }

    #[test]
    fn a_static_reference_root_is_told_apart_from_the_body() {
        // Root at the origin, still; "hips" walks 4 m; a rigid bone above the hips.
        #[rustfmt::skip]
        let c = chain_of_three(&[
            0.0, 0.0, 0.0,  0.0, 1.0, 0.0,  0.0, 1.5, 0.0,
            0.0, 0.0, 0.0,  4.0, 1.0, 0.0,  4.0, 1.5, 0.0,
        ]);
        assert!(c.reference_root());
        assert_eq!(c.body_root(), 1);
        assert_eq!(
            c.root_at(0.5),
            Some([4.0, 1.0, 0.0]),
            "the camera follows the body"
        );

        // The same chain standing still away from the origin: a real root and bone.
        #[rustfmt::skip]
        let c = chain_of_three(&[
            1.0, 0.9, 0.0,  1.0, 1.0, 0.0,  1.0, 1.5, 0.0,
            1.0, 0.9, 0.0,  1.0, 1.0, 0.0,  1.0, 1.5, 0.0,
        ]);
        assert!(!c.reference_root());
        assert_eq!(c.body_root(), 0);
    }
}
