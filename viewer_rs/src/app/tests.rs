//! The state's behaviour without a server or a window: events in, commands out
//! (`State::apply`), actions, and what they leave in the saved-sessions file.

use std::path::{Path, PathBuf};

use super::*;
use crate::client::{Command, Event, Op};
use crate::model::Generation;
use crate::pb;
use crate::saved::{self, SavedFile, SavedSession};

/// A fresh folder for one test's saved-sessions file.
fn folder(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("iec-viewer-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn state_at(dir: &Path, url: &str) -> State {
    let mut opts = Options::window(url);
    opts.saved_path = dir.join("sessions.json");
    opts.export_dir = Some(dir.display().to_string());
    State::new(opts)
}

fn entry(id: &str, url: &str, server_id: Option<&str>) -> SavedSession {
    SavedSession {
        server: url.into(),
        server_id: server_id.map(str::to_string),
        session_id: id.into(),
        secret: format!("secret-{id}"),
        engine: "generate".into(),
        created_at: 1.0,
        pinned: None,
    }
}

fn write_saved(dir: &Path, entries: Vec<SavedSession>) {
    saved::store(&dir.join("sessions.json"), &SavedFile { sessions: entries }).unwrap();
}

fn identity(id: &str, known: Vec<pb::SessionState>) -> Event {
    Event::Identity {
        server_id: Some(id.into()),
        known,
    }
}

fn resumed(commands: &[Command]) -> Vec<String> {
    commands
        .iter()
        .filter_map(|c| match c {
            Command::Resume { session_id, .. } => Some(session_id.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn a_first_start_waits_for_the_servers_identity_then_creates_a_session() {
    let dir = folder("first");
    let mut st = state_at(&dir, "http://127.0.0.1:4000");
    let first = st.take_commands();
    assert!(matches!(first[..], [Command::ListMotions, Command::Identify(ref l)] if l.is_empty()));
    st.start(None);
    assert!(
        st.take_commands().is_empty(),
        "started before the identity was known"
    );
    assert!(st.session.busy);
    let out = st.apply(identity("X", Vec::new()));
    assert!(
        out.iter().any(|c| matches!(c, Command::Create(_))),
        "{out:?}"
    );
    assert!(st.messages.hint);
}

#[test]
fn a_start_resumes_this_servers_newest_session_whatever_its_port() {
    let dir = folder("newest");
    write_saved(
        &dir,
        vec![
            entry("other", "http://127.0.0.1:4001", Some("Y")),
            entry("mine", "http://127.0.0.1:4001", Some("X")),
            entry("older", "http://127.0.0.1:3999", Some("X")),
        ],
    );
    let mut st = state_at(&dir, "http://127.0.0.1:5000");
    st.take_commands();
    st.start(None);
    let out = st.apply(identity("X", Vec::new()));
    assert_eq!(resumed(&out), ["mine"]);
    let listed: Vec<&str> = out
        .iter()
        .filter_map(|c| match c {
            Command::ListSaved(refs) => Some(refs.iter().map(|r| r.session_id.as_str())),
            _ => None,
        })
        .flatten()
        .collect();
    assert_eq!(
        listed,
        ["mine", "older"],
        "only this server's sessions are listed"
    );
}

#[test]
fn old_url_keyed_sessions_the_server_holds_move_to_its_identity() {
    let dir = folder("legacy");
    write_saved(
        &dir,
        vec![
            entry("held", "http://127.0.0.1:4001", None),
            entry("foreign", "http://127.0.0.1:4002", None),
        ],
    );
    let mut st = state_at(&dir, "http://127.0.0.1:5000");
    let first = st.take_commands();
    let Some(Command::Identify(legacy)) = first.last() else {
        panic!("{first:?}");
    };
    assert_eq!(
        legacy.len(),
        2,
        "every entry without an identity is asked about"
    );
    st.start(None);
    let held = pb::SessionState {
        session_id: "held".into(),
        current_generation_id: 4,
        ..Default::default()
    };
    let out = st.apply(identity("X", vec![held]));
    assert_eq!(resumed(&out), ["held"]);
    let file = saved::load(&dir.join("sessions.json")).unwrap();
    let by_id = |id: &str| file.sessions.iter().find(|s| s.session_id == id).unwrap();
    assert_eq!(by_id("held").server_id.as_deref(), Some("X"));
    assert_eq!(
        by_id("foreign").server_id,
        None,
        "not claimed without proof"
    );
    assert_eq!(st.saved.states["held"].current_generation_id, 4);
}

#[test]
fn a_server_without_an_identity_keeps_the_url_key() {
    let dir = folder("noid");
    write_saved(&dir, vec![entry("here", "http://127.0.0.1:4001", None)]);
    let mut st = state_at(&dir, "http://127.0.0.1:4001");
    st.take_commands();
    st.start(None);
    let out = st.apply(Event::Identity {
        server_id: None,
        known: Vec::new(),
    });
    assert_eq!(resumed(&out), ["here"]);
}

fn not_found() -> ViewerError {
    ViewerError::status(
        "http://x",
        "Loading the session",
        &tonic::Status::not_found("gone"),
    )
}

#[test]
fn errors_undo_what_their_own_command_began() {
    let dir = folder("errors");
    let mut st = state_at(&dir, "http://127.0.0.1:1");
    st.take_commands();
    st.upload(vec![dir.join("a.bvh"), dir.join("b.bvh")]);
    st.session.busy = true;
    st.apply(Event::Error(Op::Upload, not_found()));
    assert_eq!(st.library.uploading, 1);
    assert!(st.session.busy, "an upload's failure is not the session's");
    st.apply(Event::Error(Op::Export, not_found()));
    assert!(st.session.busy);
    st.apply(Event::Error(Op::Rate, not_found()));
    assert!(!st.session.busy);
    assert_eq!(st.messages.errors.len(), 3);
}

#[test]
fn a_saved_session_gone_from_the_server_is_replaced_by_a_new_one() {
    let dir = folder("gone");
    write_saved(
        &dir,
        vec![entry("gone", "http://127.0.0.1:4001", Some("X"))],
    );
    let mut st = state_at(&dir, "http://127.0.0.1:4001");
    st.take_commands();
    st.start(None);
    assert_eq!(resumed(&st.apply(identity("X", Vec::new()))), ["gone"]);
    let out = st.apply(Event::Error(Op::Resume, not_found()));
    assert!(
        out.iter().any(|c| matches!(c, Command::Create(_))),
        "{out:?}"
    );
    assert!(st.messages.errors.is_empty());
    assert!(
        st.messages
            .notice
            .as_deref()
            .unwrap()
            .contains("gone from the server")
    );
}

#[test]
fn evolve_sends_the_ratings_with_a_fresh_request_id() {
    let dir = folder("evolve");
    let mut st = state_at(&dir, "http://127.0.0.1:1");
    st.persist = false;
    st.take_commands();
    st.session.state = Some(pb::SessionState {
        engine: pb::Engine::Generate as i32,
        min_score: 1,
        max_score: 5,
        generations: vec![pb::GenerationInfo {
            generation_id: 0,
            candidate_count: 3,
            ..Default::default()
        }],
        ..Default::default()
    });
    st.session.generation = Some(Generation {
        generation_id: 0,
        candidate_count: 3,
        candidates: vec![None, None, None],
        complete: true,
    });
    st.session.scores = vec![5, 0, 1];
    let mut rates = Vec::new();
    for _ in 0..2 {
        st.evolve();
        st.session.busy = false;
        for c in st.take_commands() {
            if let Command::Rate {
                scores, request_id, ..
            } = c
            {
                rates.push((scores, request_id));
            }
        }
    }
    assert_eq!(rates.len(), 2);
    assert_eq!(rates[0].0, [5, 3, 1], "unrated = the middle of the scale");
    assert_eq!(rates[0].1.len(), 32);
    assert_ne!(rates[0].1, rates[1].1, "each Evolve is a new Rate");
}

fn retrieve_session() -> pb::SessionState {
    let levels = |l: &[pb::Level]| l.iter().map(|l| *l as i32).collect();
    pb::SessionState {
        session_id: "r".into(),
        engine: pb::Engine::Retrieve as i32,
        current_generation_id: 1,
        generations: vec![
            pb::GenerationInfo {
                generation_id: 0,
                candidate_count: 3,
                rated: true,
                levels: levels(&[pb::Level::Good, pb::Level::Normal, pb::Level::Good]),
                ..Default::default()
            },
            pb::GenerationInfo {
                generation_id: 1,
                candidate_count: 3,
                ..Default::default()
            },
        ],
        ..Default::default()
    }
}

#[test]
fn a_pinned_result_takes_the_best_cell_and_survives_a_restart() {
    let dir = folder("pin");
    let mut st = state_at(&dir, "http://127.0.0.1:4001");
    st.take_commands();
    st.apply(identity("X", Vec::new()));
    let session = |created| Event::Session {
        state: Box::new(retrieve_session()),
        secret: "s".into(),
        created,
    };
    let out = st.apply(session(true));
    assert_eq!(good_so_far(st.session.state.as_ref().unwrap()), 2);
    let b = st.best.clone().unwrap();
    assert_eq!((b.generation_id, b.index, b.pinned), (0, 0, false));
    assert!(out.iter().any(|c| matches!(c, Command::FetchBest(0))));
    st.pin(Some((1, 2)));
    let b = st.best.clone().unwrap();
    assert_eq!(
        (b.generation_id, b.index, b.pinned, b.score),
        (1, 2, true, 0)
    );
    assert!(matches!(st.take_commands()[..], [Command::FetchBest(1)]));

    // A new viewer on the same file: the pin comes back with the session.
    let mut again = state_at(&dir, "http://127.0.0.1:4999");
    again.take_commands();
    again.apply(identity("X", Vec::new()));
    again.apply(session(false));
    let b = again.best.clone().unwrap();
    assert_eq!((b.generation_id, b.index, b.pinned), (1, 2, true));
    // Unpinned: the best rated takes the cell again, and the file forgets the pin.
    again.pin(None);
    assert_eq!(
        again.best.as_ref().map(|b| (b.generation_id, b.index)),
        Some((0, 0))
    );
    let file = saved::load(&dir.join("sessions.json")).unwrap();
    assert_eq!(file.sessions[0].pinned, None);
}

/// The library's events without a server: the list arrives (and names edit's default
/// motion), a preview is asked for and ends when its motion is removed, an upload's
/// answer lowers the count of uploads in flight, a server without GetLibraryStatus is
/// not asked again.
#[test]
fn library_events_list_preview_upload_and_remove() {
    let dir = folder("library");
    let mut st = state_at(&dir, "http://127.0.0.1:1");
    st.take_commands();
    let motion = |id: &str| pb::MotionInfo {
        id: id.into(),
        name: format!("{id} name"),
        ..Default::default()
    };
    st.apply(Event::Motions(vec![motion("lib/a"), motion("lib/b")]));
    assert_eq!(
        st.form.edit_motion, "lib/a",
        "edit's default is the first motion"
    );
    assert_eq!(st.library.motions().len(), 2);
    st.form.edit_motion = "lib/b".into();
    st.apply(Event::Motions(vec![motion("lib/a")]));
    assert_eq!(st.form.edit_motion, "lib/b", "a chosen motion is kept");

    st.preview(&motion("lib/a"));
    let sent = st.take_commands();
    assert!(
        matches!(sent.as_slice(), [Command::Preview(id)] if id == "lib/a"),
        "{sent:?}"
    );
    st.apply(Event::Removed("lib/other".into()));
    assert!(st.library.preview.is_some(), "another motion's removal");
    st.apply(Event::Removed("lib/a".into()));
    assert!(st.library.preview.is_none(), "the previewed motion is gone");

    st.upload(vec![dir.join("a.bvh"), dir.join("b.bvh")]);
    assert_eq!(st.library.uploading, 2);
    st.apply(Event::Uploaded(Box::new(motion("upload/a"))));
    assert_eq!(st.library.uploading, 1);
    assert!(st.messages.notice.as_deref().unwrap().contains("upload/a"));

    assert!(st.library.status_supported);
    st.apply(Event::LibraryStatus(None));
    assert!(!st.library.status_supported);
    assert!(st.messages.errors.is_empty());
}
