//! Names made safe on this side: an upload's name, a saved export's file name, and a
//! fresh id for each Rate.

/// `s` with every character outside ASCII letters, digits, `-`, `_` and `.` replaced by
/// `_`: the letters both an upload's name and a saved file's name may use, so neither can
/// carry a path separator, a control character or a shell-hostile byte.
fn filename_chars(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The name an upload goes by: the file's stem in the letters the server accepts.
pub fn upload_name(file: &str) -> String {
    let stem = file
        .rsplit_once('.')
        .filter(|(s, ext)| !s.is_empty() && ext.eq_ignore_ascii_case("bvh"))
        .map(|(s, _)| s)
        .unwrap_or(file);
    let name = filename_chars(stem);
    let name = name.trim_matches('.').to_string();
    if name.is_empty() {
        "upload".into()
    } else {
        name
    }
}

/// The server's suggested name, reduced to one harmless path component.
pub fn safe_filename(suggested: &str, generation_id: u32, candidate_index: u32) -> String {
    let base = suggested.rsplit(['/', '\\']).next().unwrap_or("");
    let cleaned = filename_chars(base);
    let cleaned = cleaned.trim_start_matches('.').to_string();
    if cleaned.is_empty() {
        format!("generation{generation_id}_candidate{candidate_index}.bvh")
    } else if cleaned.to_ascii_lowercase().ends_with(".bvh") {
        cleaned
    } else {
        format!("{cleaned}.bvh")
    }
}

/// A fresh id for one Rate (128 random bits from the OS-seeded hasher, no extra crate).
pub fn request_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut out = String::with_capacity(32);
    for _ in 0..2 {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0),
        );
        out.push_str(&format!("{:016x}", h.finish()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filenames_stay_in_their_folder() {
        assert_eq!(safe_filename("../../etc/passwd", 1, 2), "passwd.bvh");
        assert_eq!(safe_filename("walk 01.bvh", 1, 2), "walk_01.bvh");
        assert_eq!(safe_filename("", 3, 4), "generation3_candidate4.bvh");
        assert_eq!(safe_filename("..", 3, 4), "generation3_candidate4.bvh");
    }

    #[test]
    fn upload_names_are_what_the_server_accepts() {
        assert_eq!(upload_name("my walk.bvh"), "my_walk");
        assert_eq!(upload_name("run.BVH"), "run");
        assert_eq!(upload_name(".bvh"), "bvh");
        assert_eq!(upload_name("ü.bvh"), "_");
    }

    #[test]
    fn request_ids_differ() {
        let (a, b) = (request_id(), request_id());
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
    }
}
