//! iec-motion-viewer: streams a session's candidates from the iec-motion server, animates
//! them in a grid and sends the user's ratings back.
//!
//! This file is the command line: flags, the window, and the two offscreen modes users
//! and benchmarks need (`--screenshot`, `--bench-frames`). The interface itself is the
//! library's `app::App`; the UI tests drive it in Rust (viewer_rs/tests/ui.rs).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use eframe::egui;
use eframe::egui_wgpu;
use iec_motion_viewer::app::{self, EngineKind, Panel};
use iec_motion_viewer::{client, offscreen, pb, render};

const USAGE: &str = "\
iec-motion-viewer: rate character motions into shape (iec-motion's native viewer)

usage: iec-motion-viewer [--server URL] [--token T] [--tls-ca FILE] [--resume ID|last]
       iec-motion-viewer --screenshot FILE.png [--at SECONDS] [options]
       iec-motion-viewer --bench-frames N [--bench-evolve K] [options]

  --server URL       the iec-motion server (default http://127.0.0.1:50051)
  --token T          sent as `authorization: Bearer T` (servers not on loopback need one)
  --tls-ca FILE      connect with TLS, trusting the server certificate this CA signed (PEM)
  --tls-cert FILE    with --tls-key: the viewer's own certificate, for servers that ask
  --tls-key FILE     the private key of --tls-cert (PEM)
  --resume ID|last   resume a saved session (default: the newest one of this server,
                     or a new generate session when there is none)
  --export-dir DIR   where BVH exports go (default: the current folder)
  --screenshot FILE  no window and no display, but a running server (--server): start a
                     seeded session there, render the window at --at seconds of playback
                     into FILE (PNG), exit
  --at SECONDS       playback time of the screenshot (default 1.0)
  --bench-frames N   no window, but a running server: render N frames, print `fps: N`
  --bench-evolve K   with --bench-frames: also time K Evolve-to-first-frame round trips
  --bench-library N  with --bench-frames: list N library entries in the panel (the
                     server's, repeated under distinct names; use with --panel library)
  --size WxH         offscreen size (default 1280x720)
  --engine E         offscreen session engine: generate (default), edit, retrieve
  --seed S           offscreen session seed (default 7)
  --population N     offscreen session candidates (default 8)
  --motion ID        edit: the motion to edit (default: the library's first)
  --trails           offscreen: draw the motion trails
  --panel P          offscreen: show the side panel: sessions, library or none (default)
  --print-session    offscreen: print the session id, secret, generation and cells as JSON
  --give-up SECONDS  offscreen: stop retrying an unreachable server after this (default 20)
  --version          print the version
";

#[derive(Debug, Clone)]
struct Args {
    server: String,
    token: Option<String>,
    tls: Option<client::Tls>,
    screenshot: Option<PathBuf>,
    at: f64,
    bench_frames: Option<u32>,
    bench_evolve: u32,
    bench_library: usize,
    size: [u32; 2],
    engine: EngineKind,
    seed: u64,
    population: u32,
    motion: Option<String>,
    trails: bool,
    panel: Panel,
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
        tls: None,
        screenshot: None,
        at: 1.0,
        bench_frames: None,
        bench_evolve: 0,
        bench_library: 0,
        size: [1280, 720],
        engine: EngineKind::Generate,
        seed: 7,
        population: 8,
        motion: None,
        trails: false,
        panel: Panel::Hidden,
        print_session: false,
        resume: None,
        give_up: 20.0,
        export_dir: None,
    };
    let mut server_given = None;
    let (mut ca, mut cert, mut key) = (None, None, None);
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
            "--server" => server_given = Some(v(&mut it)?),
            "--token" => a.token = Some(v(&mut it)?),
            "--tls-ca" => ca = Some(PathBuf::from(v(&mut it)?)),
            "--tls-cert" => cert = Some(PathBuf::from(v(&mut it)?)),
            "--tls-key" => key = Some(PathBuf::from(v(&mut it)?)),
            "--screenshot" => a.screenshot = Some(PathBuf::from(v(&mut it)?)),
            "--at" => a.at = num(v(&mut it)?, "--at")?,
            "--bench-frames" => a.bench_frames = Some(num(v(&mut it)?, "--bench-frames")?),
            "--bench-evolve" => a.bench_evolve = num(v(&mut it)?, "--bench-evolve")?,
            "--bench-library" => a.bench_library = num(v(&mut it)?, "--bench-library")?,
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
                let e = v(&mut it)?;
                a.engine = EngineKind::parse(&e)
                    .ok_or_else(|| format!("--engine: '{e}' is not generate, edit or retrieve"))?;
            }
            "--seed" => a.seed = num(v(&mut it)?, "--seed")?,
            "--population" => a.population = num(v(&mut it)?, "--population")?,
            "--motion" => a.motion = Some(v(&mut it)?),
            "--trails" => a.trails = true,
            "--panel" => {
                a.panel = match v(&mut it)?.as_str() {
                    "sessions" => Panel::Sessions,
                    "library" => Panel::Library,
                    "none" => Panel::Hidden,
                    o => return Err(format!("--panel: '{o}' is not sessions, library or none")),
                }
            }
            "--print-session" => a.print_session = true,
            "--resume" => a.resume = Some(v(&mut it)?),
            "--give-up" => a.give_up = num(v(&mut it)?, "--give-up")?,
            "--export-dir" => a.export_dir = Some(v(&mut it)?),
            _ => return Err(format!("unknown argument '{arg}' (see --help)")),
        }
    }
    match (ca, cert, key) {
        (Some(ca), cert, key) => {
            if cert.is_some() != key.is_some() {
                return Err("--tls-cert and --tls-key go together".into());
            }
            a.tls = Some(client::Tls { ca, cert, key });
        }
        (None, None, None) => {}
        _ => return Err("--tls-cert and --tls-key need --tls-ca".into()),
    }
    if let Some(s) = server_given {
        a.server = if s.contains("://") {
            s
        } else if a.tls.is_some() {
            format!("https://{s}")
        } else {
            format!("http://{s}")
        };
    } else if a.tls.is_some() {
        a.server = a.server.replacen("http://", "https://", 1);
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

fn client_config(args: &Args, give_up_after: Option<Duration>) -> client::Config {
    client::Config {
        server: args.server.clone(),
        token: args.token.clone(),
        tls: args.tls.clone(),
        give_up_after,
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
            .with_min_inner_size([640.0, 400.0])
            .with_drag_and_drop(true),
        depth_buffer: 24,
        multisampling: 0,
        wgpu_options,
        ..Default::default()
    };
    let cfg = client_config(args, None);
    let mut opts = app::Options::window(&args.server);
    opts.export_dir = args.export_dir.clone();
    let resume = args.resume.clone();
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
            let mut app = app::App::new(handle, opts);
            app.start(resume.as_deref());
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
    let give_up = Duration::from_secs_f64(args.give_up.max(0.0));
    let handle = client::spawn(client_config(args, Some(give_up)), None)?;
    let mut opts = app::Options::window(&args.server);
    opts.wall_clock = false;
    opts.persist = false;
    opts.export_dir = args.export_dir.clone();
    let mut app = app::App::new(handle, opts);
    app.view.panel = args.panel;
    app.view.trails = args.trails;
    app.view.play.playing = false;
    app.form.engine = args.engine;
    app.form.seed = args.seed.to_string();
    app.form.population = args.population;
    app.form.results = args.population;
    if args.engine == EngineKind::Edit || args.panel == Panel::Library || args.bench_library > 0 {
        wait_until(&mut app, "the motion library", |a| {
            !a.library.motions().is_empty()
        })?;
        if let Some(m) = &args.motion {
            app.form.edit_motion = m.clone();
        }
    }
    app.create_session();
    wait_until(
        &mut app,
        "the generation's candidates",
        app::App::generation_ready,
    )?;
    if args.bench_library > 0 {
        let real = app.library.motions().to_vec();
        let padded = (0..args.bench_library)
            .map(|i| {
                let mut m = real[i % real.len()].clone();
                m.id = format!("{}#{i}", m.id);
                m.name = format!("{} {i}", m.name);
                m
            })
            .collect();
        app.library.set_motions(padded);
    }
    app.view.play.time = args.at;
    // Two passes: egui lays out text on the first and settles on the second.
    off.frame(&mut app, Vec::new(), 0.0);
    off.frame(&mut app, Vec::new(), 0.0);
    if let Some(n) = args.bench_frames {
        bench(&mut off, &mut app, n, args.bench_evolve)?;
    }
    if let Some(path) = &args.screenshot {
        app.view.play.time = args.at;
        off.frame(&mut app, Vec::new(), 0.0);
        off.write_png(path)?;
        eprintln!("wrote {}", path.display());
    }
    if args.print_session
        && let Some(s) = &app.session.state
    {
        let rect = |r: &egui::Rect| [r.min.x, r.min.y, r.max.x, r.max.y];
        println!(
            "{}",
            serde_json::json!({
                "session_id": s.session_id,
                "secret": app.session.secret,
                "generation_id": app.session.generation.as_ref().map(|g| g.generation_id),
                "current_generation_id": s.current_generation_id,
                "cells": app.frame.cells.iter().map(rect).collect::<Vec<_>>(),
                "trail_vertices": app.frame.trail_vertices,
            })
        );
    }
    Ok(())
}

/// CPU seconds this process has used (all threads), from /proc (Linux; None elsewhere).
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name in parentheses: state is the first, utime the 12th,
    // stime the 13th, in clock ticks (100 a second on Linux).
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Applies the network's events until `done`, or fails on an error or after a minute.
fn wait_until(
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
        if let Some(e) = app.messages.errors.first() {
            return Err(e.words());
        }
        if start.elapsed() > Duration::from_secs(60) {
            return Err(format!("timed out waiting for {what}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn bench(
    off: &mut offscreen::Offscreen,
    app: &mut app::App,
    n: u32,
    evolves: u32,
) -> Result<(), String> {
    app.view.play.playing = true;
    let joints = app
        .session
        .generation
        .as_ref()
        .and_then(|g| g.candidates.iter().flatten().next().map(|c| c.num_joints()))
        .unwrap_or(0);
    let cells = app
        .session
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
    let cpu0 = process_cpu_seconds();
    let start = Instant::now();
    for _ in 0..n {
        off.frame(app, Vec::new(), 1.0 / 60.0);
    }
    off.finish();
    let secs = start.elapsed().as_secs_f64();
    let cpu = process_cpu_seconds().zip(cpu0).map(|(b, a)| b - a);
    off.pipelined = false;
    println!(
        "frames: {n} size: {}x{} candidates: {cells} joints: {joints} triangles: {} trails: {} trail_vertices: {} panel: {} library_entries: {}",
        off.size[0],
        off.size[1],
        app.frame.triangles,
        if app.view.trails { "on" } else { "off" },
        app.frame.trail_vertices,
        match app.view.panel {
            Panel::Hidden => "none",
            Panel::Sessions => "sessions",
            Panel::Library => "library",
        },
        app.library.motions().len()
    );
    println!("fps: {:.1}", n as f64 / secs);
    if let Some(c) = cpu {
        // Lavapipe draws on this process's threads, so this is the whole frame's work,
        // which other processes on a shared machine disturb less than the wall time.
        println!("cpu_ms_per_frame: {:.2}", c * 1e3 / n as f64);
    }
    let mut lat = Vec::new();
    for k in 0..evolves {
        if let Some(g) = &app.session.generation {
            let n = g.candidate_count as usize;
            app.session.scores = (0..n).map(|i| ((i + k as usize) % 5) as u32 + 1).collect();
            app.session.levels = (0..n)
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
        if app.session.evolving_since.is_none() {
            return Err("bench: Evolve did nothing".into());
        }
        let start = Instant::now();
        while app.session.evolving_since.is_some() {
            if let Some(e) = app.messages.errors.first() {
                return Err(e.words());
            }
            if start.elapsed() > Duration::from_secs(30) {
                return Err("bench: no new generation within 30 s".into());
            }
            off.frame(app, Vec::new(), 1.0 / 60.0);
        }
        if let Some(l) = app.session.last_evolve_latency {
            lat.push(l.as_secs_f64() * 1e3);
        }
        wait_until(
            app,
            "the generation's candidates",
            app::App::generation_ready,
        )?;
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
        assert!(parse(&["--panel", "x"]).unwrap_err().contains("library"));
    }

    #[test]
    fn tls_flags_make_an_https_server() {
        let a = parse(&["--tls-ca", "ca.pem", "--server", "127.0.0.1:9"])
            .unwrap()
            .unwrap();
        assert_eq!(a.server, "https://127.0.0.1:9");
        assert_eq!(a.tls.unwrap().ca, PathBuf::from("ca.pem"));
        assert!(
            parse(&["--tls-ca", "ca.pem", "--tls-cert", "c.pem"])
                .unwrap_err()
                .contains("together")
        );
        assert!(
            parse(&["--tls-key", "k.pem"])
                .unwrap_err()
                .contains("--tls-ca")
        );
    }
}
