//! iec-motion-viewer: streams a session's candidates from the iec-motion server, animates
//! them in a grid and sends the user's ratings back.
//!
//! This file is the command line: flags and the window. The two offscreen modes users
//! and benchmarks need (`--screenshot`, `--bench-frames`) are in `headless.rs`. The
//! interface itself is the library's `app::App`; the UI tests drive it in Rust
//! (viewer_rs/tests/ui.rs).

mod headless;

use std::path::PathBuf;
use std::time::Duration;

use eframe::egui;
use eframe::egui_wgpu;
use iec_motion_viewer::app::{self, EngineKind, Panel};
use iec_motion_viewer::{client, offscreen, render};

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
  --print-session    offscreen: print the session id, generation and cells as JSON
  --print-secret     with --print-session: include the session's secret (its only key)
  --give-up SECONDS  offscreen: stop retrying an unreachable server after this (default 20)
  --version          print the version
";

#[derive(Debug, Clone)]
pub(crate) struct Args {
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
    print_secret: bool,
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
        print_secret: false,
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
            "--print-secret" => a.print_secret = true,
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
        headless::run(&args)
    } else {
        window(&args)
    };
    if let Err(e) = result {
        eprintln!("iec-motion-viewer: {e}");
        std::process::exit(1);
    }
}

pub(crate) fn client_config(args: &Args, give_up_after: Option<Duration>) -> client::Config {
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
