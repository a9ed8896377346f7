//! iec-motion-viewer: streams a session's candidates from the iec-motion server, animates
//! them in a grid and sends the user's ratings back.

// API v1 only ever adds fields: request literals end in `..Default::default()` so a new
// field never breaks the build, even where every current field is already set.
#![allow(clippy::needless_update)]

mod app;
mod client;
mod model;
mod offscreen;
mod render;
mod saved;

#[allow(clippy::all, clippy::pedantic)]
mod pb {
    tonic::include_proto!("iec_motion.v1");
}

use std::path::PathBuf;
use std::time::{Duration, Instant};

use eframe::egui;
use eframe::egui_wgpu;

const USAGE: &str = "\
iec-motion-viewer: rate character motions into shape (iec-motion's native viewer)

usage: iec-motion-viewer [--server URL] [--token T]
       iec-motion-viewer --screenshot FILE.png [--at SECONDS] [options]
       iec-motion-viewer --bench-frames N [--bench-evolve K] [options]

  --server URL       the iec-motion server (default http://127.0.0.1:50051)
  --token T          sent as `authorization: Bearer T` (servers not on loopback need one)
  --screenshot FILE  no window: start a seeded session, render the window at --at seconds
                     of playback into FILE (PNG), exit
  --at SECONDS       playback time of the screenshot (default 1.0)
  --bench-frames N   no window: render N frames, print `fps: N`
  --bench-evolve K   with --bench-frames: also time K Evolve-to-first-frame round trips
  --size WxH         offscreen size (default 1280x720)
  --engine E         offscreen session engine: generate (default), edit, retrieve
  --seed S           offscreen session seed (default 7)
  --population N     offscreen session candidates (default 8)
  --motion ID        edit: the motion to edit (default: the library's first)
  --script STEPS     offscreen input, ';'-separated: `key CELL 1..5`, `click CELL left|right`,
                     `evolve`, `wait` (for the next generation), `branch GEN`,
                     `export CELL`, `sleep SECONDS`, `time SECONDS`
  --print-session    offscreen: print the session id, secret and generation as JSON
  --give-up SECONDS  offscreen: stop retrying an unreachable server after this (default 20)
  --resume ID|last   window: resume a saved session (from the saved-sessions file)
  --export-dir DIR   where BVH exports go (default: the current folder)
  --version          print the version
";

#[derive(Debug, Clone)]
struct Args {
    server: String,
    token: Option<String>,
    screenshot: Option<PathBuf>,
    at: f64,
    bench_frames: Option<u32>,
    bench_evolve: u32,
    size: [u32; 2],
    engine: app::EngineKind,
    seed: u64,
    population: u32,
    motion: Option<String>,
    script: Option<String>,
    print_session: bool,
    resume: Option<String>,
    give_up: f64,
    export_dir: Option<String>,
}

fn parse_args(mut it: impl Iterator<Item = String>) -> Result<Option<Args>, String> {
    let mut a = Args {
        server: "http://127.0.0.1:50051".into(),
        token: std::env::var("IEC_MOTION_TOKEN")
            .ok()
            .filter(|t| !t.is_empty()),
        screenshot: None,
        at: 1.0,
        bench_frames: None,
        bench_evolve: 0,
        size: [1280, 720],
        engine: app::EngineKind::Generate,
        seed: 7,
        population: 8,
        motion: None,
        script: None,
        print_session: false,
        resume: None,
        give_up: 20.0,
        export_dir: None,
    };
    fn num<T: std::str::FromStr>(s: String, flag: &str) -> Result<T, String> {
        s.parse()
            .map_err(|_| format!("{flag}: '{s}' is not a valid number"))
    }
    while let Some(arg) = it.next() {
        let (flag, inline) = match arg.split_once('=') {
            Some((f, v)) if f.starts_with("--") => (f.to_string(), Some(v.to_string())),
            _ => (arg.clone(), None),
        };
        let v = |it: &mut dyn Iterator<Item = String>| -> Result<String, String> {
            match &inline {
                Some(v) => Ok(v.clone()),
                None => it
                    .next()
                    .ok_or_else(|| format!("{flag} needs a value (see --help)")),
            }
        };
        match flag.as_str() {
            "--help" | "-h" => {
                print!("{USAGE}");
                return Ok(None);
            }
            "--version" | "-V" => {
                println!("iec-motion-viewer {}", env!("CARGO_PKG_VERSION"));
                return Ok(None);
            }
            "--server" => {
                let s = v(&mut it)?;
                a.server = if s.contains("://") {
                    s
                } else {
                    format!("http://{s}")
                };
            }
            "--token" => a.token = Some(v(&mut it)?),
            "--screenshot" => a.screenshot = Some(PathBuf::from(v(&mut it)?)),
            "--at" => a.at = num(v(&mut it)?, "--at")?,
            "--bench-frames" => a.bench_frames = Some(num(v(&mut it)?, "--bench-frames")?),
            "--bench-evolve" => a.bench_evolve = num(v(&mut it)?, "--bench-evolve")?,
            "--size" => {
                let s = v(&mut it)?;
                let (w, h) = s
                    .split_once('x')
                    .ok_or_else(|| format!("--size: '{s}' is not WIDTHxHEIGHT"))?;
                a.size = [num(w.into(), "--size")?, num(h.into(), "--size")?];
                if a.size[0] < 320 || a.size[1] < 200 || a.size[0] > 8192 || a.size[1] > 8192 {
                    return Err(format!("--size: {s} is outside 320x200 .. 8192x8192"));
                }
            }
            "--engine" => {
                a.engine = match v(&mut it)?.as_str() {
                    "generate" => app::EngineKind::Generate,
                    "edit" => app::EngineKind::Edit,
                    "retrieve" => app::EngineKind::Retrieve,
                    o => return Err(format!("--engine: '{o}' is not generate, edit or retrieve")),
                }
            }
            "--seed" => a.seed = num(v(&mut it)?, "--seed")?,
            "--population" => a.population = num(v(&mut it)?, "--population")?,
            "--motion" => a.motion = Some(v(&mut it)?),
            "--script" => a.script = Some(v(&mut it)?),
            "--print-session" => a.print_session = true,
            "--resume" => a.resume = Some(v(&mut it)?),
            "--give-up" => a.give_up = num(v(&mut it)?, "--give-up")?,
            "--export-dir" => a.export_dir = Some(v(&mut it)?),
            _ => return Err(format!("unknown argument '{arg}' (see --help)")),
        }
    }
    Ok(Some(a))
}

fn main() {
    let args = match parse_args(std::env::args().skip(1)) {
        Ok(Some(a)) => a,
        Ok(None) => return,
        Err(e) => {
            eprintln!("iec-motion-viewer: {e}");
            std::process::exit(2);
        }
    };
    if std::env::var_os("NODEVICE_SELECT").is_none() {
        // Mesa's device-select layer probes Wayland and X11 displays to rank GPUs, and
        // prints errors for the one that is absent; the viewer ranks adapters itself
        // (offscreen needs no display at all).
        // SAFETY: still single-threaded here, before any thread is started.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
    let result = if args.screenshot.is_some() || args.bench_frames.is_some() {
        headless(&args)
    } else {
        window(&args)
    };
    if let Err(e) = result {
        eprintln!("iec-motion-viewer: {e}");
        std::process::exit(1);
    }
}

fn window(args: &Args) -> Result<(), String> {
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.instance_descriptor.backends =
        egui_wgpu::wgpu::Backends::from_env().unwrap_or(egui_wgpu::wgpu::Backends::VULKAN);
    setup.native_adapter_selector = Some(std::sync::Arc::new(|adapters, _surface| {
        offscreen::pick_adapter(adapters).ok_or_else(|| {
            "no Vulkan device: install a Vulkan driver (Debian: mesa-vulkan-drivers)".to_string()
        })
    }));
    let wgpu_options = egui_wgpu::WgpuConfiguration {
        wgpu_setup: setup.into(),
        ..Default::default()
    };
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("iec-motion")
            .with_inner_size([1280.0, 720.0])
            .with_min_inner_size([640.0, 400.0]),
        depth_buffer: 24,
        multisampling: 0,
        wgpu_options,
        ..Default::default()
    };
    let cfg = client::Config {
        server: args.server.clone(),
        token: args.token.clone(),
        give_up_after: None,
    };
    let server = args.server.clone();
    let resume = args.resume.clone();
    let export_dir = args.export_dir.clone();
    eframe::run_native(
        "iec-motion",
        options,
        Box::new(move |cc| {
            let rs = cc
                .wgpu_render_state
                .as_ref()
                .ok_or("the wgpu renderer did not start")?;
            rs.renderer
                .write()
                .callback_resources
                .insert(render::Renderer3d::new(&rs.device, rs.target_format));
            cc.egui_ctx.set_visuals(egui::Visuals::dark());
            let ctx = cc.egui_ctx.clone();
            let handle = client::spawn(
                cfg,
                Some(std::sync::Arc::new(move || ctx.request_repaint())),
            )?;
            let mut app = app::App::new(handle, server);
            if let Some(d) = export_dir {
                app.export_dir = d;
            }
            if let Some(r) = &resume {
                app.resume_saved(r);
            }
            Ok(Box::new(Window(app)))
        }),
    )
    .map_err(|e| format!("cannot open the window: {e}"))
}

struct Window(app::App);

impl eframe::App for Window {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.0.ui(ui);
        // The frame is presented right after this returns; close enough for the
        // Evolve-to-first-frame figure shown in the top bar.
        self.0.frame_done();
    }

    fn clear_color(&self, _visuals: &egui::Visuals) -> [f32; 4] {
        app::CELL_BG.to_normalized_gamma_f32()
    }
}

/// Offscreen: a seeded session, rendered without a window.
fn headless(args: &Args) -> Result<(), String> {
    let [w, h] = args.size;
    let mut off = offscreen::Offscreen::new(w, h)?;
    eprintln!("renderer: {}", off.adapter_name);
    let handle = client::spawn(
        client::Config {
            server: args.server.clone(),
            token: args.token.clone(),
            give_up_after: Some(Duration::from_secs_f64(args.give_up.max(0.0))),
        },
        None,
    )?;
    let mut app = app::App::new(handle, args.server.clone());
    app.wall_clock = false;
    app.persist = false;
    app.side_panel = false;
    if let Some(d) = &args.export_dir {
        app.export_dir = d.clone();
    }
    app.play.playing = false;
    app.form.engine = args.engine;
    app.form.seed = args.seed.to_string();
    app.form.population = args.population;
    app.form.results = args.population;
    if args.engine == app::EngineKind::Edit {
        wait_until(&mut off, &mut app, "the motion library", |a| {
            !a.motions.is_empty()
        })?;
        if let Some(m) = &args.motion {
            app.form.edit_motion = m.clone();
        }
    }
    app.create_session();
    wait_for_generation(&mut off, &mut app)?;
    app.play.time = args.at;
    if let Some(script) = &args.script {
        run_script(&mut off, &mut app, script)?;
    }
    // Two passes: egui lays out text on the first and settles on the second.
    off.frame(&mut app, Vec::new(), 0.0);
    off.frame(&mut app, Vec::new(), 0.0);
    if let Some(n) = args.bench_frames {
        bench(&mut off, &mut app, n, args.bench_evolve)?;
    }
    if let Some(path) = &args.screenshot {
        app.play.time = args.at;
        off.frame(&mut app, Vec::new(), 0.0);
        off.write_png(path)?;
        eprintln!("wrote {}", path.display());
    }
    if args.print_session
        && let Some(s) = &app.session
    {
        println!(
            "{}",
            serde_json::json!({
                "session_id": s.session_id,
                "secret": app.secret,
                "generation_id": app.generation.as_ref().map(|g| g.generation_id),
                "current_generation_id": s.current_generation_id,
                "cells": app.frame.cells.iter().map(|r| [r.min.x, r.min.y, r.max.x, r.max.y]).collect::<Vec<_>>(),
            })
        );
    }
    Ok(())
}

/// Renders frames (so events are applied) until `done`, or fails after a minute.
fn wait_until(
    off: &mut offscreen::Offscreen,
    app: &mut app::App,
    what: &str,
    done: impl Fn(&app::App) -> bool,
) -> Result<(), String> {
    let start = Instant::now();
    loop {
        app.poll();
        if done(app) {
            return Ok(());
        }
        if let Some(e) = app.errors.first() {
            return Err(e.clone());
        }
        if start.elapsed() > Duration::from_secs(60) {
            return Err(format!("timed out waiting for {what}"));
        }
        std::thread::sleep(Duration::from_millis(5));
        let _ = &off;
    }
}

fn wait_for_generation(off: &mut offscreen::Offscreen, app: &mut app::App) -> Result<(), String> {
    wait_until(off, app, "the generation's candidates", |a| {
        !a.busy
            && a.generation.as_ref().is_some_and(|g| g.complete)
            && a.session
                .as_ref()
                .zip(a.generation.as_ref())
                .is_some_and(|(s, g)| s.current_generation_id == g.generation_id)
    })
}

fn cell_point(app: &app::App, cell: usize) -> Result<egui::Pos2, String> {
    app.frame
        .cells
        .get(cell)
        .map(|r| r.center())
        .ok_or_else(|| {
            format!(
                "script: there is no cell {cell} (cells 0..{})",
                app.frame.cells.len()
            )
        })
}

fn key_event(key: egui::Key, pressed: bool) -> egui::Event {
    egui::Event::Key {
        key,
        physical_key: Some(key),
        pressed,
        repeat: false,
        modifiers: egui::Modifiers::NONE,
    }
}

/// Drives the interface with real egui input events, as a person's mouse and keys would.
fn run_script(
    off: &mut offscreen::Offscreen,
    app: &mut app::App,
    script: &str,
) -> Result<(), String> {
    // Lay out once so the cells exist.
    off.frame(app, Vec::new(), 0.0);
    off.frame(app, Vec::new(), 0.0);
    for step in script.split(';').map(str::trim).filter(|s| !s.is_empty()) {
        let words: Vec<&str> = step.split_whitespace().collect();
        match words.as_slice() {
            ["key", cell, level] => {
                let cell: usize = cell
                    .parse()
                    .map_err(|_| format!("script: bad cell in '{step}'"))?;
                let key = match *level {
                    "1" => egui::Key::Num1,
                    "2" => egui::Key::Num2,
                    "3" => egui::Key::Num3,
                    "4" => egui::Key::Num4,
                    "5" => egui::Key::Num5,
                    _ => return Err(format!("script: '{step}': the level must be 1 to 5")),
                };
                let p = cell_point(app, cell)?;
                off.frame(app, vec![egui::Event::PointerMoved(p)], 0.0);
                off.frame(app, vec![key_event(key, true)], 0.0);
                off.frame(app, vec![key_event(key, false)], 0.0);
            }
            ["click", cell, button] => {
                let cell: usize = cell
                    .parse()
                    .map_err(|_| format!("script: bad cell in '{step}'"))?;
                let button = match *button {
                    "left" => egui::PointerButton::Primary,
                    "right" => egui::PointerButton::Secondary,
                    _ => return Err(format!("script: '{step}': left or right")),
                };
                let p = cell_point(app, cell)?;
                let press = |pressed| egui::Event::PointerButton {
                    pos: p,
                    button,
                    pressed,
                    modifiers: egui::Modifiers::NONE,
                };
                off.frame(app, vec![egui::Event::PointerMoved(p)], 0.0);
                off.frame(app, vec![press(true)], 0.0);
                off.frame(app, vec![press(false)], 0.0);
            }
            ["evolve"] => {
                off.frame(app, vec![key_event(egui::Key::Enter, true)], 0.0);
                off.frame(app, vec![key_event(egui::Key::Enter, false)], 0.0);
                if app.evolving_since.is_none() {
                    return Err(
                        "script: Evolve did nothing (is the generation rated already?)".into(),
                    );
                }
            }
            ["wait"] => {
                wait_for_generation(off, app)?;
                off.frame(app, Vec::new(), 0.0);
            }
            ["sleep", secs] => {
                let secs: f64 = secs
                    .parse()
                    .map_err(|_| format!("script: bad seconds in '{step}'"))?;
                eprintln!("script: sleeping {secs} s");
                let until = Instant::now() + Duration::from_secs_f64(secs);
                while Instant::now() < until {
                    app.poll();
                    std::thread::sleep(Duration::from_millis(20));
                }
                app.errors.clear();
                eprintln!("script: awake");
            }
            ["export", cell] => {
                let cell: usize = cell
                    .parse()
                    .map_err(|_| format!("script: bad cell in '{step}'"))?;
                app.notice = None;
                app.export(cell);
                wait_until(off, app, "the export", |a| a.notice.is_some())?;
                eprintln!("script: {}", app.notice.as_deref().unwrap_or(""));
            }
            ["branch", g] => {
                let g: u32 = g
                    .parse()
                    .map_err(|_| format!("script: bad generation in '{step}'"))?;
                app.branch(g);
                wait_until(off, app, "the branch", |a| {
                    a.session.as_ref().is_some_and(|s| {
                        s.generations.iter().any(|x| {
                            x.generation_id == s.current_generation_id
                                && x.parent_id == Some(g)
                                && !x.rated
                        })
                    })
                })?;
                wait_for_generation(off, app)?;
            }
            ["time", t] => {
                app.play.time = t
                    .parse()
                    .map_err(|_| format!("script: bad time in '{step}'"))?
            }
            _ => return Err(format!("script: cannot read the step '{step}'")),
        }
        if let Some(e) = app.errors.first() {
            return Err(e.clone());
        }
    }
    Ok(())
}

fn bench(
    off: &mut offscreen::Offscreen,
    app: &mut app::App,
    n: u32,
    evolves: u32,
) -> Result<(), String> {
    app.play.playing = true;
    let joints = app
        .generation
        .as_ref()
        .and_then(|g| g.candidates.iter().flatten().next().map(|c| c.num_joints()))
        .unwrap_or(0);
    let cells = app
        .generation
        .as_ref()
        .map(|g| g.candidate_count)
        .unwrap_or(0);
    // Warm up (shader compilation, first uploads).
    for _ in 0..5 {
        off.frame(app, Vec::new(), 1.0 / 60.0);
    }
    // One frame in flight, as a swapchain allows: the CPU builds frame n+1 while the
    // GPU draws frame n.
    off.pipelined = true;
    let start = Instant::now();
    for _ in 0..n {
        off.frame(app, Vec::new(), 1.0 / 60.0);
    }
    off.finish();
    let secs = start.elapsed().as_secs_f64();
    off.pipelined = false;
    println!(
        "frames: {n} size: {}x{} candidates: {cells} joints: {joints} triangles: {}",
        off.size[0], off.size[1], app.frame.triangles
    );
    println!("fps: {:.1}", n as f64 / secs);
    let mut lat = Vec::new();
    for k in 0..evolves {
        if let Some(g) = &app.generation {
            let n = g.candidate_count as usize;
            app.scores = (0..n).map(|i| ((i + k as usize) % 5) as u32 + 1).collect();
            app.levels = (0..n)
                .map(|i| {
                    if (i + k as usize).is_multiple_of(3) {
                        pb::Level::Good
                    } else {
                        pb::Level::Normal
                    }
                })
                .collect();
        }
        app.evolve();
        if app.evolving_since.is_none() {
            return Err("bench: Evolve did nothing".into());
        }
        let start = Instant::now();
        while app.evolving_since.is_some() {
            if let Some(e) = app.errors.first() {
                return Err(e.clone());
            }
            if start.elapsed() > Duration::from_secs(30) {
                return Err("bench: no new generation within 30 s".into());
            }
            off.frame(app, Vec::new(), 1.0 / 60.0);
        }
        if let Some(l) = app.last_evolve_latency {
            lat.push(l.as_secs_f64() * 1e3);
        }
        wait_for_generation(off, app)?;
    }
    if !lat.is_empty() {
        lat.sort_by(f64::total_cmp);
        println!(
            "evolve_to_first_frame_ms: median {:.1} max {:.1} (n={})",
            lat[lat.len() / 2],
            lat[lat.len() - 1],
            lat.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(v: &[&str]) -> Result<Option<Args>, String> {
        parse_args(v.iter().map(|s| s.to_string()))
    }

    #[test]
    fn flags_parse_and_bad_ones_say_why() {
        let a = parse(&["--server", "127.0.0.1:9", "--at=2.5", "--size", "800x600"])
            .unwrap()
            .unwrap();
        assert_eq!(a.server, "http://127.0.0.1:9");
        assert_eq!(a.at, 2.5);
        assert_eq!(a.size, [800, 600]);
        assert!(parse(&["--at", "soon"]).unwrap_err().contains("--at"));
        assert!(parse(&["--bogus"]).unwrap_err().contains("unknown"));
        assert!(parse(&["--size", "10x10"]).unwrap_err().contains("outside"));
        assert!(parse(&["--engine", "x"]).unwrap_err().contains("generate"));
    }
}
