//! UI tests: the viewer's real `App` driven by egui_kittest (mouse and keyboard events,
//! AccessKit queries) against a real `iec-motion serve` on loopback, started by each
//! test. What reaches the server is read back from it with a separate gRPC client.
//!
//! The server is the repository's Python package: `$IEC_MOTION_PYTHON`, else the CI
//! venv's python, else `python3`, with PYTHONPATH=server_py.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use eframe::egui::{self, Key, PointerButton, Pos2, Vec2};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use iec_motion_viewer::app::{App, EngineKind, Options, Panel};
use iec_motion_viewer::client;
use iec_motion_viewer::pb;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn python() -> String {
    if let Ok(p) = std::env::var("IEC_MOTION_PYTHON") {
        return p;
    }
    let venv = "/var/cache/iec-motion/venv/bin/python";
    if Path::new(venv).is_file() {
        return venv.into();
    }
    "python3".into()
}

/// This run's folder under cargo's temporary folder for tests; the first call removes
/// those of earlier runs whose process is gone.
fn run_dir() -> PathBuf {
    static CLEAN: std::sync::Once = std::sync::Once::new();
    let base = Path::new(env!("CARGO_TARGET_TMPDIR"));
    CLEAN.call_once(|| {
        for e in std::fs::read_dir(base).into_iter().flatten().flatten() {
            let pid = e
                .file_name()
                .to_str()
                .and_then(|n| n.strip_prefix("ui-"))
                .and_then(|p| p.parse::<u32>().ok());
            if let Some(pid) = pid
                && pid != std::process::id()
                && !Path::new(&format!("/proc/{pid}")).exists()
            {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    });
    base.join(format!("ui-{}", std::process::id()))
}

/// A scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let d = run_dir().join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One cache folder for every server of this test run: the library's prepared tables
/// are built once, not per test.
fn shared_cache() -> PathBuf {
    run_dir().join("cache")
}

struct Server {
    child: Option<Child>,
    port: u16,
    dir: PathBuf,
    /// More `serve` options.
    args: Vec<String>,
}

impl Server {
    fn start(dir: &Path) -> Self {
        Self::start_with(dir, &[])
    }

    fn start_with(dir: &Path, args: &[&str]) -> Self {
        let mut s = Self {
            child: None,
            port: 0,
            dir: dir.to_path_buf(),
            args: args.iter().map(|a| a.to_string()).collect(),
        };
        s.spawn();
        s
    }

    fn spawn(&mut self) {
        let log = std::fs::File::create(self.dir.join("server.log")).unwrap();
        let mut child = Command::new(python())
            .args(["-m", "iec_motion", "serve", "--host", "127.0.0.1", "--port"])
            .arg(self.port.to_string())
            .arg("--data-dir")
            .arg(self.dir.join("data"))
            .arg("--cache-dir")
            .arg(shared_cache())
            .args(&self.args)
            .env("PYTHONPATH", Path::new(REPO).join("server_py"))
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start the server with {}: {e}", python()));
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        let Some(addr) = line.trim().strip_prefix("listening on ") else {
            let _ = child.kill();
            let log = std::fs::read_to_string(self.dir.join("server.log")).unwrap_or_default();
            panic!("the server did not start: {line:?}\n{log}");
        };
        self.port = addr.rsplit(':').next().unwrap().parse().unwrap();
        // Keep reading its stdout so it never blocks on a full pipe.
        std::thread::spawn(move || for _ in out.lines() {});
        self.child = Some(child);
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// SIGKILL: nothing is flushed, as in a crash.
    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Starts again on the same port and data.
    fn restart(&mut self) {
        self.kill();
        self.spawn();
    }

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    /// The session as the server has it, read with a client of its own.
    fn session(&self, id: &str, secret: &str) -> pb::SessionState {
        let url = self.url();
        Self::rt().block_on(async move {
            let mut c = pb::session_service_client::SessionServiceClient::connect(url)
                .await
                .unwrap();
            c.get_session(pb::SessionRef {
                session_id: id.into(),
                secret: secret.into(),
            })
            .await
            .unwrap()
            .into_inner()
        })
    }

    fn export(&self, id: &str, secret: &str, generation_id: u32, candidate_index: u32) -> String {
        let url = self.url();
        let req = pb::CandidateRef {
            session_id: id.into(),
            secret: secret.into(),
            generation_id,
            candidate_index,
        };
        Self::rt().block_on(async move {
            let mut c = pb::session_service_client::SessionServiceClient::connect(url)
                .await
                .unwrap();
            c.export_candidate(req).await.unwrap().into_inner().bvh
        })
    }

    fn motions(&self) -> Vec<pb::MotionInfo> {
        let url = self.url();
        Self::rt().block_on(async move {
            let mut c = pb::library_service_client::LibraryServiceClient::connect(url)
                .await
                .unwrap();
            c.list_motions(pb::ListMotionsRequest {})
                .await
                .unwrap()
                .into_inner()
                .motions
        })
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The App as the window makes it, with its saved sessions and exports in `dir`.
fn harness(server: &Server, dir: &Path) -> Harness<'static, App> {
    let handle = client::spawn(
        client::Config {
            server: server.url(),
            token: None,
            tls: None,
            give_up_after: Some(Duration::from_secs(30)),
        },
        None,
    )
    .unwrap();
    let mut opts = Options::window(&server.url());
    opts.saved_path = dir.join("sessions.json");
    opts.export_dir = Some(dir.join("exports").display().to_string());
    opts.wall_clock = false;
    let app = App::new(handle, opts);
    Harness::builder()
        .with_size(Vec2::new(1280.0, 720.0))
        .build_ui_state(
            |ui, app: &mut App| {
                app.ui(ui);
                // As the window does once the frame is presented.
                app.frame_done();
            },
            app,
        )
}

/// Runs frames until `done`; fails on a shown error or after 90 s.
#[track_caller]
fn wait(h: &mut Harness<'_, App>, what: &str, done: impl Fn(&App) -> bool) {
    let start = Instant::now();
    loop {
        h.step();
        if done(h.state()) {
            return;
        }
        if let Some(e) = h.state().messages.errors.first() {
            panic!(
                "waiting for {what}: the viewer shows an error: {}",
                e.words()
            );
        }
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "timed out waiting for {what}; the connection: {:?}; the library: {:?}",
            h.state().net.connection,
            h.state().library.status
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn wait_ready(h: &mut Harness<'_, App>, generation: u32) {
    wait(h, &format!("generation {generation}"), |a| {
        a.generation_ready()
            && a.session
                .generation
                .as_ref()
                .is_some_and(|g| g.generation_id == generation)
    });
    // Lay out the cells of what arrived.
    h.run_steps(2);
}

fn cell_center(h: &Harness<'_, App>, cell: usize) -> Pos2 {
    h.state().frame.cells[cell].center()
}

fn press_on_cell(h: &mut Harness<'_, App>, cell: usize, key: Key) {
    h.hover_at(cell_center(h, cell));
    h.key_press(key);
    h.run_steps(1);
}

fn click_cell(h: &mut Harness<'_, App>, cell: usize, button: PointerButton) {
    let pos = cell_center(h, cell);
    h.hover_at(pos);
    for pressed in [true, false] {
        h.event(egui::Event::PointerButton {
            pos,
            button,
            pressed,
            modifiers: egui::Modifiers::NONE,
        });
    }
    h.run_steps(1);
}

fn ids(h: &Harness<'_, App>) -> (String, String) {
    let a = h.state();
    let s = a.session.state.as_ref().expect("a session");
    (s.session_id.clone(), a.session.secret.clone())
}

/// Generation `g` of the server's state of a session, which must be rated.
#[track_caller]
fn rated(st: &pb::SessionState, g: u32) -> &pb::GenerationInfo {
    let info = st
        .generations
        .iter()
        .find(|i| i.generation_id == g)
        .unwrap_or_else(|| panic!("no generation {g} on the server"));
    assert!(info.rated, "generation {g} is not rated on the server");
    info
}

const NUM: [Key; 5] = [Key::Num1, Key::Num2, Key::Num3, Key::Num4, Key::Num5];

#[test]
fn first_start_lands_in_a_session_and_ratings_by_keys_and_clicks_reach_the_server() {
    let dir = scratch("first-start");
    let server = Server::start(&dir);
    let mut h = harness(&server, &dir);
    // No saved session: the first start creates a generate session at once.
    h.state_mut().start(None);
    wait_ready(&mut h, 0);
    assert_eq!(h.state().engine(), Some(EngineKind::Generate));
    h.get_by_label_contains("then Enter to evolve");
    let saved = std::fs::read_to_string(dir.join("sessions.json")).unwrap();
    let (id, secret) = ids(&h);
    assert!(saved.contains(&id), "the session was not saved: {saved}");

    // Keys 1-5 on hovered cells; the last one on a cell wins.
    for (cell, level) in [(0, 5), (1, 1), (3, 4), (6, 2), (1, 2)] {
        press_on_cell(&mut h, cell, NUM[level - 1]);
    }
    // Buttons under the cells: cell 4's "5", then cell 7's "1".
    h.get_all_by_label(" 5 ").nth(4).unwrap().click();
    h.run_steps(3);
    h.get_all_by_label(" 1 ").nth(7).unwrap().click();
    h.run_steps(3);
    assert_eq!(h.state().session.scores, [5, 2, 0, 4, 5, 0, 2, 1]);
    h.key_press(Key::Enter);
    wait_ready(&mut h, 1);
    assert!(
        h.query_by_label_contains("then Enter to evolve").is_none(),
        "the hint stays after the first Evolve"
    );
    let st = server.session(&id, &secret);
    let first = rated(&st, 0);
    // Unrated cells go as the middle of the scale.
    assert_eq!(first.scores, [5, 2, 3, 4, 5, 3, 2, 1]);
    assert_eq!(st.current_generation_id, 1);
}

#[test]
fn first_start_replaces_a_saved_session_the_server_no_longer_has() {
    let dir = scratch("gone");
    let server = Server::start(&dir);
    let gone = "AAAAAAAAAAAAAAAAAAAAAA";
    let saved = serde_json::json!({"sessions": [{
        "server": server.url(), "session_id": gone, "secret": "x".repeat(32),
        "engine": "generate", "created_at": 1.0,
    }]});
    std::fs::write(dir.join("sessions.json"), saved.to_string()).unwrap();
    let mut h = harness(&server, &dir);
    h.state_mut().start(None);
    wait_ready(&mut h, 0);
    let (id, _) = ids(&h);
    assert_ne!(id, gone);
    let notice = h.state().messages.notice.clone().unwrap_or_default();
    assert!(notice.contains("gone from the server"), "{notice:?}");
    h.get_by_label_contains("then Enter to evolve");
}

#[test]
fn retrieve_clicks_reach_the_server_as_levels() {
    let dir = scratch("retrieve");
    let server = Server::start(&dir);
    let mut h = harness(&server, &dir);
    h.state_mut().form.engine = EngineKind::Retrieve;
    h.state_mut().form.seed = "3".into();
    // The descriptor is chosen where the engine's other options are, in the sessions
    // panel (open at start), and reaches the server.
    assert_eq!(h.state().view.panel, Panel::Sessions);
    h.run_steps(2);
    h.get_by_label("descriptor").click();
    h.run_steps(2);
    h.get_by_label("lma").click();
    h.run_steps(2);
    h.get_by_label("Create session").click();
    h.run_steps(2);
    wait_ready(&mut h, 0);
    let (id, secret) = ids(&h);
    match server.session(&id, &secret).options {
        Some(pb::session_state::Options::Retrieve(r)) => assert_eq!(r.descriptor, "lma"),
        other => panic!("not a retrieve session: {other:?}"),
    }
    let n = h.state().frame.cells.len();
    assert!(n >= 8, "{n} cells");
    for (cell, button) in [
        (0, PointerButton::Primary),
        (2, PointerButton::Secondary),
        (5, PointerButton::Primary),
        (5, PointerButton::Primary),
        (7, PointerButton::Primary),
    ] {
        click_cell(&mut h, cell, button);
    }
    h.key_press(Key::Enter);
    wait_ready(&mut h, 1);
    let st = server.session(&id, &secret);
    let first = rated(&st, 0);
    let mut want = vec![pb::Level::Normal as i32; n];
    want[0] = pb::Level::Good as i32;
    want[2] = pb::Level::Bad as i32;
    want[7] = pb::Level::Good as i32;
    let mut got = first.levels.clone();
    got.resize(n, pb::Level::Normal as i32);
    assert_eq!(got, want);

    // Issue 23: the count of good ratings, and a result pinned as "the one", which a
    // later start of the viewer shows again.
    h.run_steps(2);
    h.get_by_label_contains("2 rated good so far");
    assert!(!h.state().best.as_ref().unwrap().pinned);
    h.get_all_by_label("pin").nth(3).unwrap().click();
    h.run_steps(2);
    let b = h.state().best.clone().unwrap();
    assert_eq!((b.generation_id, b.index, b.pinned), (1, 3, true));
    h.get_by_label("unpin");
    drop(h);
    let mut h = harness(&server, &dir);
    h.state_mut().start(None);
    wait_ready(&mut h, 1);
    assert_eq!(ids(&h).0, id);
    let b = h
        .state()
        .best
        .clone()
        .expect("the pinned result after a restart");
    assert_eq!((b.generation_id, b.index, b.pinned), (1, 3, true));
    // Unpinned, the newest good one takes the cell again.
    h.run_steps(2);
    h.get_by_label("unpin").click();
    h.run_steps(2);
    let b = h.state().best.clone().unwrap();
    assert_eq!((b.generation_id, b.index, b.pinned), (0, 0, false));
}

#[test]
fn best_so_far_survives_evolves_exports_and_branching() {
    let dir = scratch("best");
    let server = Server::start(&dir);
    let mut h = harness(&server, &dir);
    h.state_mut().form.seed = "11".into();
    h.state_mut().create_session();
    wait_ready(&mut h, 0);
    assert!(h.state().best.is_none() && h.state().frame.best_cell.is_none());
    press_on_cell(&mut h, 2, Key::Num5);
    press_on_cell(&mut h, 4, Key::Num4);
    h.key_press(Key::Enter);
    wait_ready(&mut h, 1);
    let best = h
        .state()
        .best
        .clone()
        .expect("a best candidate after rating a 5");
    assert_eq!((best.generation_id, best.index, best.score), (0, 2, 5));
    let c = best
        .candidate
        .as_ref()
        .expect("its frames, kept from generation 0");
    assert!(c.frames_received > 0 && c.frames_received == c.num_frames);
    assert!(h.state().frame.best_cell.is_some(), "no pinned cell");
    h.get_by_label("rated 5");

    // A 4 in the next generation does not replace a 5.
    press_on_cell(&mut h, 0, Key::Num4);
    h.key_press(Key::Enter);
    wait_ready(&mut h, 2);
    let b = h.state().best.clone().unwrap();
    assert_eq!((b.generation_id, b.index), (0, 2));

    // The pinned cell's BVH button exports the best candidate (the last BVH button).
    h.get_all_by_label("BVH").last().unwrap().click();
    h.run_steps(2);
    wait(&mut h, "the export", |a| a.messages.notice.is_some());
    let files: Vec<_> = std::fs::read_dir(dir.join("exports"))
        .unwrap()
        .flatten()
        .collect();
    assert_eq!(files.len(), 1);
    let text = std::fs::read_to_string(files[0].path()).unwrap();
    let (id, secret) = ids(&h);
    assert!(text.starts_with("HIERARCHY"));
    assert_eq!(
        text,
        server.export(&id, &secret, 0, 2),
        "not the best candidate"
    );

    // Branch from generation 0 in the sessions panel; the best stays.
    h.get_by_label("branch 0").scroll_to_me();
    h.run_steps(3);
    h.get_by_label("branch 0").click();
    h.run_steps(2);
    wait(&mut h, "the branch", |a| {
        a.generation_ready() && a.session.generation.as_ref().unwrap().generation_id == 3
    });
    let st = server.session(&id, &secret);
    let current = st
        .generations
        .iter()
        .find(|g| g.generation_id == st.current_generation_id)
        .unwrap();
    assert_eq!(st.current_generation_id, 3);
    assert!(current.parent_id == Some(0) && !current.rated);
    let b = h.state().best.clone().unwrap();
    assert_eq!((b.generation_id, b.index), (0, 2));
}

#[test]
fn trails_toggle_by_button_and_key() {
    let dir = scratch("trails");
    let server = Server::start(&dir);
    let mut h = harness(&server, &dir);
    h.state_mut().create_session();
    wait_ready(&mut h, 0);
    assert_eq!(h.state().frame.trail_vertices, 0);
    h.get_by_label("Trails").click();
    h.run_steps(3);
    assert!(h.state().view.trails);
    let on = h.state().frame.trail_vertices;
    // Root, two hands and two feet per cell, each a path of many points.
    let cells = h.state().frame.cells.len() as u32;
    assert!(
        on >= cells * 5 * 20,
        "{on} trail vertices for {cells} cells"
    );
    h.hover_at(cell_center(&h, 0));
    h.key_press(Key::T);
    h.run_steps(2);
    assert!(!h.state().view.trails);
    assert_eq!(h.state().frame.trail_vertices, 0);
}

fn write(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
}

#[derive(Debug)]
struct Dropped(PathBuf);

impl egui::DroppedFile for Dropped {
    fn path(&self) -> &Path {
        &self.0
    }
    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}

fn drop_file(h: &mut Harness<'_, App>, path: &Path) {
    h.input_mut()
        .dropped_files
        .push(Arc::new(Dropped(path.to_path_buf())));
    h.run_steps(1);
}

const BVH: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
1 90 0 0 5 0 0 5 0
2 90 0 0 10 0 0 10 0
";

#[test]
fn library_panel_lists_the_motions_previews_and_uploads() {
    let dir = scratch("library");
    let server = Server::start(&dir);
    let mut h = harness(&server, &dir);
    h.get_by_label("Library").click();
    h.run_steps(2);
    assert_eq!(h.state().view.panel, Panel::Library);
    wait(&mut h, "the motion list", |a| {
        !a.library.motions().is_empty()
    });
    h.run_steps(2);
    let motions = server.motions();
    assert!(!motions.is_empty());
    // Only the rows in view are drawn: each motion is found through the filter (by
    // its id, which is unique), as a person looks for one in a large library.
    for m in &motions {
        h.state_mut().library.filter = m.id.to_uppercase();
        h.run_steps(2);
        assert!(
            h.query_all_by_label(&m.name).next().is_some(),
            "{} is not in the library panel filtered by {}",
            m.name,
            m.id
        );
    }
    h.state_mut().library.filter.clear();
    h.run_steps(2);
    let facts = iec_motion_viewer::app::motion_facts(&motions[0]);
    assert!(
        h.query_all_by_label(&facts).next().is_some(),
        "no '{facts}'"
    );

    // A click previews the motion in the grid.
    h.get_all_by_label(&motions[0].name).next().unwrap().click();
    h.run_steps(2);
    wait(&mut h, "the preview", |a| {
        a.library
            .preview
            .as_ref()
            .and_then(|p| p.generation.as_ref())
            .is_some_and(|g| g.complete && g.has_frames())
    });
    let p = h.state().library.preview.clone().unwrap();
    assert_eq!(p.motion_id, motions[0].id);
    let c = p.generation.unwrap().candidates[0].clone().unwrap();
    // The viewer asks for at most 60 frames a second: every k-th frame of the motion.
    let step = (c.frame_time / motions[0].frame_time).round() as u32;
    assert!(
        step >= 1 && 1.0 / c.frame_time <= 60.0 * 1.001,
        "{step} {}",
        c.frame_time
    );
    assert_eq!(c.num_frames, motions[0].num_frames.div_ceil(step));

    // A malformed file dropped on the window: the server's line and column, in words.
    let bad = dir.join("broken walk.bvh");
    write(
        &bad,
        &BVH.replace("1 90 0 0 5 0 0 5 0", "1 90 0 oops 5 0 0 5 0"),
    );
    drop_file(&mut h, &bad);
    let start = Instant::now();
    while h.state().messages.errors.is_empty() {
        assert!(start.elapsed() < Duration::from_secs(60), "no upload error");
        h.step();
        std::thread::sleep(Duration::from_millis(10));
    }
    let e = h.state().messages.errors[0].clone();
    assert_eq!(e.code(), Some(tonic::Code::InvalidArgument), "{e:?}");
    let (line, column) = e.location().unwrap_or_else(|| panic!("no place in {e:?}"));
    assert_eq!((line, column), (20, 8), "{e:?}");
    h.run_steps(2);
    h.get_by_label_contains("line 20, column 8");
    h.get_by_label_contains("Uploading broken walk.bvh");

    // A good one appears in the list; the uploader may remove it.
    let good = dir.join("tiny_wave.bvh");
    write(&good, BVH);
    h.state_mut().messages.errors.clear();
    drop_file(&mut h, &good);
    wait(&mut h, "the upload", |a| {
        a.library.uploading == 0 && a.library.motions().iter().any(|m| m.name == "tiny_wave")
    });
    // It is listed (found through the filter: only the rows in view are drawn).
    h.state_mut().library.filter = "tiny".into();
    h.run_steps(2);
    h.get_by_label("tiny_wave");
    let up = server
        .motions()
        .into_iter()
        .find(|m| m.name == "tiny_wave")
        .expect("the upload on the server");
    assert!(up.uploaded);
    if up.owned_by_caller {
        h.get_by_label("Remove").scroll_to_me();
        h.run_steps(3);
        h.get_by_label("Remove").click();
        h.run_steps(2);
        wait(&mut h, "the removal", |a| {
            !a.library.motions().iter().any(|m| m.name == "tiny_wave")
        });
        assert!(!server.motions().iter().any(|m| m.name == "tiny_wave"));
    } else {
        // A server from before owned uploads: nothing to remove from here.
        assert!(h.query_by_label("Remove").is_none());
    }
}

/// RESOURCE_EXHAUSTED says "ask for less" (here: at the upload quota), which no retry
/// cures: its error shows on the first answer, with no "not ready" or "reconnecting"
/// retry in between. Made certain with a server that takes no upload at all.
#[test]
fn a_quota_answer_shows_at_once_without_a_retry() {
    let dir = scratch("quota");
    let server = Server::start_with(&dir, &["--max-uploads-per-client", "0"]);
    let mut h = harness(&server, &dir);
    // The library loaded: what follows is the upload's own answer.
    wait(&mut h, "the motion list", |a| {
        !a.library.motions().is_empty()
    });
    let file = dir.join("tiny_wave.bvh");
    write(&file, BVH);
    drop_file(&mut h, &file);
    let start = Instant::now();
    let mut retried = false;
    while h.state().messages.errors.is_empty() {
        assert!(start.elapsed() < Duration::from_secs(60), "no upload error");
        h.step();
        retried = retried
            || matches!(
                h.state().net.connection,
                client::Connection::Waiting(_) | client::Connection::Reconnecting(_)
            );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!retried, "a quota answer was retried");
    let e = h.state().messages.errors[0].clone();
    assert_eq!(e.code(), Some(tonic::Code::ResourceExhausted), "{e:?}");
    assert!(!server.motions().iter().any(|m| m.name == "tiny_wave"));
    h.run_steps(2);
    h.get_by_label_contains("Uploading tiny_wave.bvh");
}

#[test]
fn a_rating_survives_a_server_restart_before_evolve() {
    let dir = scratch("restart");
    let mut server = Server::start(&dir);
    let mut h = harness(&server, &dir);
    h.state_mut().create_session();
    wait_ready(&mut h, 0);
    press_on_cell(&mut h, 0, Key::Num5);
    server.restart();
    h.key_press(Key::Enter);
    wait_ready(&mut h, 1);
    let (id, secret) = ids(&h);
    let st = server.session(&id, &secret);
    assert!(st.generations[0].rated);
    assert_eq!(st.generations[0].scores[0], 5);
}

/// Issue 26: `iec-motion run` picks a free port each time; the second run on the same
/// data dir must resume the first run's session at its generation. Then an entry saved
/// by an older viewer (keyed by an old URL, no server identity) is still found.
#[test]
fn a_second_run_on_another_port_resumes_the_first_runs_session() {
    let dir = scratch("two-runs");
    let (id, first_url) = {
        let server = Server::start(&dir);
        let mut h = harness(&server, &dir);
        h.state_mut().start(None);
        wait_ready(&mut h, 0);
        press_on_cell(&mut h, 0, Key::Num5);
        h.key_press(Key::Enter);
        wait_ready(&mut h, 1);
        (ids(&h).0, server.url())
    };
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sessions.json")).unwrap()).unwrap();
    assert!(
        saved["sessions"][0]["server_id"]
            .as_str()
            .is_some_and(|s| !s.is_empty()),
        "saved without the server's identity: {saved}"
    );

    let second = Server::start(&dir);
    assert_ne!(
        second.url(),
        first_url,
        "the second run must be on another port"
    );
    let mut h = harness(&second, &dir);
    h.state_mut().start(None);
    wait_ready(&mut h, 1);
    assert_eq!(
        ids(&h).0,
        id,
        "the second run did not resume the first run's session"
    );
    assert!(h.state().messages.notice.is_none());
    drop(h);

    // The same entry as an older viewer wrote it: keyed by a URL no server has now.
    let mut old = saved.clone();
    let entry = old["sessions"][0].as_object_mut().unwrap();
    entry.remove("server_id");
    entry.insert("server".into(), "http://127.0.0.1:1".into());
    std::fs::write(dir.join("sessions.json"), old.to_string()).unwrap();
    let mut h = harness(&second, &dir);
    h.state_mut().start(None);
    wait_ready(&mut h, 1);
    assert_eq!(ids(&h).0, id, "the old URL-keyed entry was not migrated");
    let migrated = std::fs::read_to_string(dir.join("sessions.json")).unwrap();
    assert!(migrated.contains("server_id"), "{migrated}");
}
