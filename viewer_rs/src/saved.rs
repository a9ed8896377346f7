//! Saved sessions: ids and secrets in a small JSON file under the user's data folder
//! ($XDG_DATA_HOME/iec-motion/sessions.json, else ~/.local/share/...), so a session can be
//! resumed after the viewer or the server restarts. The secret is the session's only key,
//! so the file is written owner-only.
//!
//! A session belongs to the server's data dir, not to its address: `iec-motion run`
//! picks a new port each time. Entries are keyed by the server's identity
//! (`LibraryStatus.server_id`, the same on every run on one data dir); the URL is kept
//! only for servers without one and for entries written before identities existed,
//! which `App` migrates once the server proves it holds them (`ServerKey`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SavedSession {
    /// The URL the session was last used at.
    pub server: String,
    /// The server's identity; None for servers without one and for entries written
    /// before identities existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server_id: Option<String>,
    pub session_id: String,
    pub secret: String,
    pub engine: String,
    pub created_at: f64,
    /// retrieve: the result pinned as "the one", [generation, candidate]. A choice of
    /// the person at this viewer that changes nothing the server breeds, so it lives
    /// here beside the secret (whoever resumes the session has this file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pinned: Option<[u32; 2]>,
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

/// Which saved sessions belong to the server the viewer talks to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ServerKey {
    /// The server's identity: its entries, wherever they were saved.
    Id(String),
    /// A server without an identity: the entries without one saved at this URL.
    Url(String),
}

impl ServerKey {
    pub fn holds(&self, s: &SavedSession) -> bool {
        match self {
            Self::Id(id) => s.server_id.as_deref() == Some(id),
            Self::Url(url) => s.server_id.is_none() && s.server == *url,
        }
    }
}

impl SavedFile {
    /// Adds or replaces (same id: session ids are random, unique across servers) a
    /// session, newest first.
    pub fn upsert(&mut self, s: SavedSession) {
        self.sessions.retain(|o| o.session_id != s.session_id);
        self.sessions.insert(0, s);
    }

    pub fn remove(&mut self, session_id: &str) {
        self.sessions.retain(|o| o.session_id != session_id);
    }

    pub fn for_server<'a>(&'a self, key: &'a ServerKey) -> impl Iterator<Item = &'a SavedSession> {
        self.sessions.iter().filter(move |s| key.holds(s))
    }

    /// Entries written without a server identity (older viewers, older servers).
    pub fn legacy(&self) -> impl Iterator<Item = &SavedSession> {
        self.sessions.iter().filter(|s| s.server_id.is_none())
    }

    /// Gives the server identity `id` to the entries without one that it holds: those
    /// saved at `url` (what the old URL key meant) and those whose ids are in
    /// `known` (the server proved it has them, whatever port they were saved at).
    /// Returns how many changed.
    pub fn adopt(&mut self, id: &str, url: &str, known: &[String]) -> usize {
        let mut n = 0;
        for s in &mut self.sessions {
            if s.server_id.is_none() && (s.server == url || known.contains(&s.session_id)) {
                s.server_id = Some(id.to_string());
                s.server = url.to_string();
                n += 1;
            }
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(id: &str) -> SavedSession {
        SavedSession {
            server: "http://a".into(),
            server_id: None,
            pinned: None,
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
        f.remove("a");
        assert_eq!(f.for_server(&ServerKey::Url("http://a".into())).count(), 1);
        std::fs::write(&path, "not json").unwrap();
        assert!(load(&path).unwrap_err().contains("move it away"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn old_url_keyed_entries_move_to_the_server_that_holds_them() {
        // Written by an older viewer: no server_id field at all.
        let old = r#"{"sessions": [
            {"server": "http://127.0.0.1:4001", "session_id": "a", "secret": "k",
             "engine": "generate", "created_at": 1.0},
            {"server": "http://127.0.0.1:4002", "session_id": "b", "secret": "k",
             "engine": "edit", "created_at": 2.0},
            {"server": "http://127.0.0.1:4003", "session_id": "c", "secret": "k",
             "engine": "edit", "created_at": 3.0}]}"#;
        let mut f: SavedFile = serde_json::from_str(old).unwrap();
        assert_eq!(f.legacy().count(), 3);
        let url = ServerKey::Url("http://127.0.0.1:4001".into());
        assert_eq!(f.for_server(&url).count(), 1);
        // A new run at port 4005: it holds "b" (saved at 4002), not "c"; "a" was saved
        // at another URL and is not claimed.
        assert_eq!(f.adopt("X", "http://127.0.0.1:4005", &["b".into()]), 1);
        let x = ServerKey::Id("X".into());
        let ids: Vec<&str> = f.for_server(&x).map(|s| s.session_id.as_str()).collect();
        assert_eq!(ids, ["b"]);
        assert_eq!(f.sessions[1].server, "http://127.0.0.1:4005");
        // The URL key no longer sees an entry that has an identity.
        assert_eq!(
            f.for_server(&ServerKey::Url("http://127.0.0.1:4002".into()))
                .count(),
            0
        );
        // Same URL as the old key: adopted without proof, as the URL key did.
        assert_eq!(f.adopt("Y", "http://127.0.0.1:4003", &[]), 1);
        assert_eq!(f.for_server(&ServerKey::Id("Y".into())).count(), 1);
        let text = serde_json::to_string(&f).unwrap();
        assert_eq!(serde_json::from_str::<SavedFile>(&text).unwrap(), f);
    }
}
