//! Saved sessions: ids and secrets in a small JSON file under the user's data folder
//! ($XDG_DATA_HOME/iec-motion/sessions.json, else ~/.local/share/...), so a session can be
//! resumed after the viewer or the server restarts. The secret is the session's only key,
//! so the file is written owner-only.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SavedSession {
    pub server: String,
    pub session_id: String,
    pub secret: String,
    pub engine: String,
    pub created_at: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SavedFile {
    pub sessions: Vec<SavedSession>,
}

/// Where the file lives; IEC_MOTION_VIEWER_DATA overrides (tests, several profiles).
pub fn default_path() -> PathBuf {
    if let Some(d) = std::env::var_os("IEC_MOTION_VIEWER_DATA") {
        return PathBuf::from(d).join("sessions.json");
    }
    let base = std::env::var_os("XDG_DATA_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
        .unwrap_or_else(|| PathBuf::from("."));
    base.join("iec-motion").join("sessions.json")
}

/// Reads the file; a missing file is an empty list, a corrupt one an error in words.
pub fn load(path: &Path) -> Result<SavedFile, String> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text).map_err(|e| {
            format!(
                "{} is not a saved-sessions file ({e}); move it away to start afresh",
                path.display()
            )
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(SavedFile::default()),
        Err(e) => Err(format!("cannot read {}: {e}", path.display())),
    }
}

/// Writes atomically (temporary file, then rename) so a crash never leaves half a file.
pub fn store(path: &Path, file: &SavedFile) -> Result<(), String> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(file).map_err(|e| e.to_string())?;
    write_private(&tmp, text.as_bytes())
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

#[cfg(unix)]
fn write_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    f.write_all(bytes)
}

#[cfg(not(unix))]
fn write_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    std::fs::write(path, bytes)
}

impl SavedFile {
    /// Adds or replaces (same server and id) a session, newest first.
    pub fn upsert(&mut self, s: SavedSession) {
        self.sessions
            .retain(|o| !(o.server == s.server && o.session_id == s.session_id));
        self.sessions.insert(0, s);
    }

    pub fn remove(&mut self, server: &str, session_id: &str) {
        self.sessions
            .retain(|o| !(o.server == server && o.session_id == session_id));
    }

    pub fn for_server<'a>(&'a self, server: &'a str) -> impl Iterator<Item = &'a SavedSession> {
        self.sessions.iter().filter(move |s| s.server == server)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(id: &str) -> SavedSession {
        SavedSession {
            server: "http://a".into(),
            session_id: id.into(),
            secret: "k".into(),
            engine: "generate".into(),
            created_at: 1.0,
        }
    }

    #[test]
    fn round_trip_and_upsert() {
        let dir = std::env::temp_dir().join(format!("iec-viewer-test-{}", std::process::id()));
        let path = dir.join("sessions.json");
        let mut f = load(&path).unwrap();
        assert!(f.sessions.is_empty());
        f.upsert(s("a"));
        f.upsert(s("b"));
        f.upsert(s("a"));
        assert_eq!(
            f.sessions
                .iter()
                .map(|x| x.session_id.as_str())
                .collect::<Vec<_>>(),
            ["a", "b"]
        );
        store(&path, &f).unwrap();
        assert_eq!(load(&path).unwrap(), f);
        f.remove("http://a", "a");
        assert_eq!(f.for_server("http://a").count(), 1);
        std::fs::write(&path, "not json").unwrap();
        assert!(load(&path).unwrap_err().contains("move it away"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
