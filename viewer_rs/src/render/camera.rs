//! The orbit camera all cells share, each around its own skeleton, and the 4x4 matrix
//! maths it needs (column-major, wgpu's 0..1 depth range).

/// A column-major 4x4 matrix.
pub type Mat4 = [[f32; 4]; 4];

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt().max(1e-12);
    [a[0] / l, a[1] / l, a[2] / l]
}

/// Column-major product a * b.
pub fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut r = [[0.0; 4]; 4];
    for (c, col) in r.iter_mut().enumerate() {
        for (row, v) in col.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[k][row] * b[c][k]).sum();
        }
    }
    r
}

/// General 4x4 inverse (column-major), by cofactors; None when singular.
pub fn invert(m: &Mat4) -> Option<Mat4> {
    // Flatten row-major: a[r*4+c] = m[c][r].
    let mut a = [0.0f64; 16];
    for c in 0..4 {
        for r in 0..4 {
            a[r * 4 + c] = m[c][r] as f64;
        }
    }
    let mut inv = [0.0f64; 16];
    let minor = |r0: usize, c0: usize| -> f64 {
        let rows: Vec<usize> = (0..4).filter(|&r| r != r0).collect();
        let cols: Vec<usize> = (0..4).filter(|&c| c != c0).collect();
        let e = |i: usize, j: usize| a[rows[i] * 4 + cols[j]];
        e(0, 0) * (e(1, 1) * e(2, 2) - e(1, 2) * e(2, 1))
            - e(0, 1) * (e(1, 0) * e(2, 2) - e(1, 2) * e(2, 0))
            + e(0, 2) * (e(1, 0) * e(2, 1) - e(1, 1) * e(2, 0))
    };
    for r in 0..4 {
        for c in 0..4 {
            let sign = if (r + c) % 2 == 0 { 1.0 } else { -1.0 };
            // inverse = adjugate / det; adjugate is the transposed cofactor matrix.
            inv[c * 4 + r] = sign * minor(r, c);
        }
    }
    let det: f64 = (0..4).map(|c| a[c] * inv[c * 4]).sum();
    if det.abs() < 1e-30 {
        return None;
    }
    let mut out = [[0.0f32; 4]; 4];
    for c in 0..4 {
        for r in 0..4 {
            out[c][r] = (inv[r * 4 + c] / det) as f32;
        }
    }
    Some(out)
}

/// Right-handed view matrix, column-major.
pub fn look_at(eye: [f32; 3], target: [f32; 3], up: [f32; 3]) -> Mat4 {
    let f = normalize(sub(target, eye));
    let s = normalize(cross(f, up));
    let u = cross(s, f);
    [
        [s[0], u[0], -f[0], 0.0],
        [s[1], u[1], -f[1], 0.0],
        [s[2], u[2], -f[2], 0.0],
        [-dot(s, eye), -dot(u, eye), dot(f, eye), 1.0],
    ]
}

/// Right-handed perspective with wgpu's 0..1 depth range, column-major.
pub fn perspective(fovy: f32, aspect: f32, near: f32, far: f32) -> Mat4 {
    let f = 1.0 / (fovy * 0.5).tan();
    [
        [f / aspect, 0.0, 0.0, 0.0],
        [0.0, f, 0.0, 0.0],
        [0.0, 0.0, far / (near - far), -1.0],
        [0.0, 0.0, near * far / (near - far), 0.0],
    ]
}

/// The orbit camera shared by all cells; each cell applies it around its own skeleton.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orbit {
    pub yaw: f32,
    pub pitch: f32,
    pub zoom: f32,
    /// Pan in units of skeleton height, in the view plane (right, up).
    pub pan: [f32; 2],
}

impl Default for Orbit {
    fn default() -> Self {
        Self {
            yaw: 0.6,
            pitch: 0.28,
            zoom: 1.0,
            pan: [0.0, 0.0],
        }
    }
}

pub const FOVY: f32 = 0.7;

impl Orbit {
    /// Camera for a cell whose skeleton stands `height` tall at `focus` (x, z: where it
    /// stands; y: how far its lowest joint is off the floor) with its floor at `floor_y`;
    /// returns (view_proj, eye).
    pub fn cell_camera(
        &self,
        focus: [f32; 3],
        height: f32,
        floor_y: f32,
        aspect: f32,
    ) -> (Mat4, [f32; 3]) {
        let h = height.max(0.3);
        let half_v = 0.62 * h;
        let half_h = 0.55 * h;
        let t = (FOVY * 0.5).tan();
        let dist = (half_v / t).max(half_h / (t * aspect.max(0.1))) * 1.15 / self.zoom.max(0.05);
        let (cy, sy) = (self.yaw.cos(), self.yaw.sin());
        let (cp, sp) = (self.pitch.cos(), self.pitch.sin());
        let back = [sy * cp, sp, cy * cp];
        let right = normalize(cross([0.0, 1.0, 0.0], back));
        let up = cross(back, right);
        let mut target = [focus[0], floor_y + 0.5 * h + focus[1], focus[2]];
        for k in 0..3 {
            target[k] += (right[k] * self.pan[0] + up[k] * self.pan[1]) * h;
        }
        let eye = [
            target[0] + back[0] * dist,
            target[1] + back[1] * dist,
            target[2] + back[2] * dist,
        ];
        let view = look_at(eye, target, [0.0, 1.0, 0.0]);
        let near = (dist * 0.05).max(0.01);
        let proj = perspective(FOVY, aspect.max(0.1), near, dist * 20.0 + 50.0);
        (mul(&proj, &view), eye)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
        let v = [p[0], p[1], p[2], 1.0];
        let mut o = [0.0; 4];
        for (row, out) in o.iter_mut().enumerate() {
            *out = (0..4).map(|k| m[k][row] * v[k]).sum();
        }
        [o[0] / o[3], o[1] / o[3], o[2] / o[3]]
    }

    #[test]
    fn camera_sees_the_whole_skeleton() {
        let orbit = Orbit::default();
        let (vp, _) = orbit.cell_camera([2.0, 0.0, -1.0], 1.7, 0.0, 1.0);
        for p in [
            [2.0, 0.0, -1.0],
            [2.0, 1.7, -1.0],
            [2.4, 1.0, -1.0],
            [1.6, 1.0, -1.0],
        ] {
            let c = apply(&vp, p);
            assert!(c[0].abs() < 1.0 && c[1].abs() < 1.0, "{p:?} -> {c:?}");
            assert!(c[2] > 0.0 && c[2] < 1.0, "depth {c:?}");
        }
        // Head above feet on screen.
        assert!(apply(&vp, [2.0, 1.7, -1.0])[1] > apply(&vp, [2.0, 0.0, -1.0])[1]);
    }

    #[test]
    fn inverse_undoes_the_camera() {
        let (vp, _) = Orbit::default().cell_camera([0.5, 0.0, 0.2], 1.7, 0.0, 1.3);
        let inv = invert(&vp).unwrap();
        let id = mul(&vp, &inv);
        for (c, col) in id.iter().enumerate() {
            for (r, v) in col.iter().enumerate() {
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-3, "{id:?}");
            }
        }
    }
}
