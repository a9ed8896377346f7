//! The offscreen modes: `--screenshot` (a seeded session rendered into a PNG) and
//! `--bench-frames` (frames a second of the whole window, and Evolve to first frame),
//! both through the same `App::ui` as the window.

use std::time::{Duration, Instant};

use eframe::egui;
use iec_motion_viewer::app::{self, EngineKind, Panel};
use iec_motion_viewer::{client, offscreen, pb};

use super::{Args, client_config};

/// Offscreen: a seeded session, rendered without a window.
pub fn run(args: &Args) -> Result<(), String> {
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
    wait_until(&mut app, "the generation's candidates", |a| {
        a.generation_ready()
    })?;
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
        let mut out = serde_json::json!({
            "session_id": s.session_id,
            "generation_id": app.session.generation.as_ref().map(|g| g.generation_id),
            "current_generation_id": s.current_generation_id,
            "cells": app.frame.cells.iter().map(rect).collect::<Vec<_>>(),
            "trail_vertices": app.frame.trail_vertices,
        });
        // The secret is the session's only key: printed only when asked for.
        if args.print_secret {
            out["secret"] = app.session.secret.clone().into();
        }
        println!("{out}");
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

/// How long a headless run waits for what it needs: generous, since on a loaded two-core
/// machine a cold server's first Generate table alone can take a minute.
const WAIT: Duration = Duration::from_secs(180);

/// Applies the network's events until `done`, or fails on an error or after WAIT (a
/// server still preparing its library answers UNAVAILABLE meanwhile, and is retried).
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
        if start.elapsed() > WAIT {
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
    off.stats = offscreen::FrameStats::default();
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
    println!("frame_ms: {:.2}", secs * 1e3 / n as f64);
    if let Some(c) = cpu {
        // Lavapipe draws on this process's threads, so this is the whole frame's work,
        // which other processes on a shared machine disturb less than the wall time.
        println!("cpu_ms_per_frame: {:.2}", c * 1e3 / n as f64);
    }
    // The interface's share: egui's layout (App::ui) and tessellation on the UI thread,
    // and the triangles of egui's meshes (text and widgets) lavapipe must draw.
    let s = off.stats;
    let per = |x: f64| x * 1e3 / s.frames.max(1) as f64;
    println!(
        "ui_ms_per_frame: {:.2} tessellate_ms_per_frame: {:.2} egui_triangles_per_frame: {}",
        per(s.ui_seconds),
        per(s.tessellate_seconds),
        s.egui_triangles / s.frames.max(1)
    );
    if app.view.panel == Panel::Library && !app.library.motions().is_empty() {
        filter_frames(off, app);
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
        wait_until(app, "the generation's candidates", |a| a.generation_ready())?;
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

/// With the library panel open: the whole frame (GPU work included) right after each
/// change of the name filter, as a person types a name letter by letter and clears it;
/// the filter must answer within that frame (issue 21).
fn filter_frames(off: &mut offscreen::Offscreen, app: &mut app::App) {
    let name = app.library.motions()[0].name.to_lowercase();
    let mut typed: Vec<String> = (1..=name.chars().count().min(6))
        .map(|k| name.chars().take(k).collect())
        .collect();
    typed.push(String::new());
    let (mut worst, mut total) = (0.0f64, 0.0);
    let (mut filter_worst, mut filter_total) = (0.0f64, 0.0);
    for needle in &typed {
        app.library.filter = needle.clone();
        // The filter alone (its answer, cached until the next change), then the frame.
        let t = Instant::now();
        app.library.matching();
        let filter_ms = t.elapsed().as_secs_f64() * 1e3;
        off.frame(app, Vec::new(), 1.0 / 60.0);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        worst = worst.max(ms);
        total += ms;
        filter_worst = filter_worst.max(filter_ms);
        filter_total += filter_ms;
    }
    let n = typed.len() as f64;
    println!(
        "filter_frame_ms: mean {:.2} worst {:.2} (n={}, typing {name:?} then clearing it)",
        total / n,
        worst,
        typed.len()
    );
    println!(
        "filter_ms: mean {:.3} worst {:.3} ({} entries)",
        filter_total / n,
        filter_worst,
        app.library.motions().len()
    );
}
