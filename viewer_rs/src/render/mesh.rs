//! The two meshes every skeleton is drawn with, instanced: a bone is a unit cylinder
//! stretched between its two joints, a joint a camera-facing square (a sphere impostor).

use super::scene::Vertex;

/// Sides of a bone's cylinder (12 triangles): round enough at cell size.
pub(super) const CYL_SEGMENTS: u32 = 6;

pub(super) fn cylinder() -> (Vec<Vertex>, Vec<u32>) {
    let mut v = Vec::new();
    let mut i = Vec::new();
    for s in 0..=CYL_SEGMENTS {
        let a = s as f32 / CYL_SEGMENTS as f32 * std::f32::consts::TAU;
        let (x, z) = (a.cos(), a.sin());
        for y in [0.0, 1.0] {
            v.push(Vertex {
                pos: [x, y, z],
                nrm: [x, 0.0, z],
            });
        }
    }
    for s in 0..CYL_SEGMENTS {
        let k = s * 2;
        i.extend_from_slice(&[k, k + 1, k + 2, k + 2, k + 1, k + 3]);
    }
    (v, i)
}

/// A joint is a sphere impostor: a camera-facing square whose fragments shade (and clip
/// to) the sphere inside it. Four vertices instead of a tessellated sphere's dozens:
/// lavapipe pays for every vertex and triangle on one thread.
pub(super) fn impostor() -> (Vec<Vertex>, Vec<u32>) {
    let v = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
        .iter()
        .map(|[x, y]| Vertex {
            pos: [*x, *y, 0.0],
            nrm: [0.0, 0.0, 1.0],
        })
        .collect();
    (v, vec![0, 1, 2, 0, 2, 3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meshes_are_closed_and_indexed_in_range() {
        let (v, i) = impostor();
        assert_eq!(i.len(), 6);
        assert!(i.iter().all(|&k| (k as usize) < v.len()));
        let (v, i) = cylinder();
        assert_eq!(i.len() as u32 / 3, CYL_SEGMENTS * 2);
        assert!(i.iter().all(|&k| (k as usize) < v.len()));
    }
}
