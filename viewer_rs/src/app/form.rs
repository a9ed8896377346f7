//! The "new session" form: its fields, their checks, the request they make, and the
//! widgets that edit them.

use eframe::egui;

use crate::pb;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EngineKind {
    Generate,
    Edit,
    Retrieve,
}

impl EngineKind {
    pub fn from_pb(e: i32) -> Self {
        match pb::Engine::try_from(e) {
            Ok(pb::Engine::Edit) => Self::Edit,
            Ok(pb::Engine::Retrieve) => Self::Retrieve,
            _ => Self::Generate,
        }
    }
    pub fn to_pb(self) -> pb::Engine {
        match self {
            Self::Generate => pb::Engine::Generate,
            Self::Edit => pb::Engine::Edit,
            Self::Retrieve => pb::Engine::Retrieve,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Generate => "generate",
            Self::Edit => "edit",
            Self::Retrieve => "retrieve",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "generate" => Some(Self::Generate),
            "edit" => Some(Self::Edit),
            "retrieve" => Some(Self::Retrieve),
            _ => None,
        }
    }
}

/// The "new session" form; zero / empty fields mean the preset's value.
#[derive(Clone, Debug)]
pub struct NewSession {
    pub engine: EngineKind,
    pub preset: String,
    pub population: u32,
    pub seed: String,
    pub gene_length: u32,
    pub blend_frames: u32,
    pub metric: String,
    pub blend: String,
    pub edit_motion: String,
    pub weight_min: f64,
    pub weight_max: f64,
    pub representation: String,
    pub crossover: String,
    pub results: u32,
    /// Retrieve's descriptor: "motion" (the rich one), "lma" (the paper's 18 features)
    /// or empty (the preset's).
    pub descriptor: String,
    pub normalisation: String,
    pub window_seconds: f64,
}

impl Default for NewSession {
    fn default() -> Self {
        Self {
            engine: EngineKind::Generate,
            preset: "default".into(),
            population: 8,
            seed: String::new(),
            gene_length: 0,
            blend_frames: 0,
            metric: String::new(),
            blend: String::new(),
            edit_motion: String::new(),
            weight_min: 0.0,
            weight_max: 2.0,
            representation: String::new(),
            crossover: String::new(),
            results: 8,
            descriptor: String::new(),
            normalisation: String::new(),
            window_seconds: 0.0,
        }
    }
}

impl NewSession {
    pub fn request(&self) -> Result<pb::CreateSessionRequest, String> {
        let seed = match self.seed.trim() {
            "" => None,
            s => Some(s.parse::<u64>().map_err(|_| {
                format!("The seed '{s}' is not a whole number (leave it empty for a random one).")
            })?),
        };
        let options = match self.engine {
            EngineKind::Generate => {
                pb::create_session_request::Options::Generate(pb::GenerateOptions {
                    gene_length: self.gene_length,
                    blend_frames: self.blend_frames,
                    metric: self.metric.clone(),
                    blend: self.blend.clone(),
                    ..Default::default()
                })
            }
            EngineKind::Edit => {
                if self.edit_motion.is_empty() {
                    return Err("Pick the motion to edit first.".into());
                }
                if self.weight_min > self.weight_max {
                    return Err("The lowest weight must not exceed the highest.".into());
                }
                pb::create_session_request::Options::Edit(pb::EditOptions {
                    motion_id: self.edit_motion.clone(),
                    weight_min: Some(self.weight_min),
                    weight_max: Some(self.weight_max),
                    representation: self.representation.clone(),
                    crossover: self.crossover.clone(),
                    ..Default::default()
                })
            }
            EngineKind::Retrieve => {
                pb::create_session_request::Options::Retrieve(pb::RetrieveOptions {
                    results: self.results,
                    descriptor: self.descriptor.clone(),
                    normalisation: self.normalisation.clone(),
                    window_seconds: self.window_seconds,
                    ..Default::default()
                })
            }
        };
        Ok(pb::CreateSessionRequest {
            engine: self.engine.to_pb() as i32,
            ga: Some(pb::GaOptions {
                preset: self.preset.clone(),
                population: if self.engine == EngineKind::Retrieve {
                    0
                } else {
                    self.population
                },
                ..Default::default()
            }),
            options: Some(options),
            seed,
            ..Default::default()
        })
    }

    /// The form's widgets; `motions` fills edit's motion list.
    pub fn ui(&mut self, ui: &mut egui::Ui, motions: &[pb::MotionInfo]) {
        egui::ComboBox::from_label("engine")
            .selected_text(self.engine.name())
            .show_ui(ui, |ui| {
                for e in [EngineKind::Generate, EngineKind::Edit, EngineKind::Retrieve] {
                    ui.selectable_value(&mut self.engine, e, e.name());
                }
            });
        combo(ui, "preset", &mut self.preset, &["default", "paper"]);
        ui.horizontal(|ui| {
            ui.label("seed");
            ui.add(
                egui::TextEdit::singleline(&mut self.seed)
                    .hint_text("random")
                    .desired_width(90.0),
            );
        });
        match self.engine {
            EngineKind::Generate => {
                drag(ui, "population", &mut self.population);
                drag(ui, "gene length (0 = preset)", &mut self.gene_length);
                drag(ui, "blend frames (0 = preset)", &mut self.blend_frames);
                combo(
                    ui,
                    "metric",
                    &mut self.metric,
                    &["", "point_cloud", "paper"],
                );
                combo(ui, "blend", &mut self.blend, &["", "slerp", "euler_lerp"]);
            }
            EngineKind::Edit => {
                drag(ui, "population", &mut self.population);
                let name = motions
                    .iter()
                    .find(|m| m.id == self.edit_motion)
                    .map(|m| m.name.clone())
                    .unwrap_or_else(|| self.edit_motion.clone());
                egui::ComboBox::from_label("motion")
                    .selected_text(name)
                    .width(150.0)
                    .show_ui(ui, |ui| {
                        for m in motions {
                            ui.selectable_value(
                                &mut self.edit_motion,
                                m.id.clone(),
                                format!("{} ({:.1} s)", m.name, m.duration),
                            );
                        }
                    });
                ui.horizontal(|ui| {
                    ui.label("weights");
                    ui.add(
                        egui::DragValue::new(&mut self.weight_min)
                            .speed(0.05)
                            .range(-4.0..=4.0),
                    );
                    ui.label("to");
                    ui.add(
                        egui::DragValue::new(&mut self.weight_max)
                            .speed(0.05)
                            .range(-4.0..=8.0),
                    );
                });
                combo(
                    ui,
                    "representation",
                    &mut self.representation,
                    &["", "rotvec", "unwrapped_euler", "euler"],
                );
                combo(
                    ui,
                    "crossover",
                    &mut self.crossover,
                    &["", "blend", "one_point"],
                );
            }
            EngineKind::Retrieve => {
                drag(ui, "results per generation", &mut self.results);
                combo(
                    ui,
                    "descriptor",
                    &mut self.descriptor,
                    &["", "motion", "lma"],
                )
                .on_hover_text(
                    "What is compared: \"motion\", the rich motion descriptor, or \"lma\", \
                         the paper's 18 Laban features (scaled by the normalisation)",
                );
                ui.add_enabled_ui(self.descriptor != "motion", |ui| {
                    combo(
                        ui,
                        "normalisation",
                        &mut self.normalisation,
                        &["", "log-zscore", "zscore", "raw"],
                    )
                    .on_hover_text("How the \"lma\" descriptor is scaled");
                });
                ui.horizontal(|ui| {
                    ui.label("window seconds");
                    ui.add(
                        egui::DragValue::new(&mut self.window_seconds)
                            .speed(0.1)
                            .range(0.0..=30.0),
                    );
                });
            }
        }
    }
}

/// A choice among `options` ("" shows as "(preset)"); the combo's response, for a hover
/// text.
fn combo(ui: &mut egui::Ui, label: &str, value: &mut String, options: &[&str]) -> egui::Response {
    let shown = |v: &str| {
        if v.is_empty() {
            "(preset)".to_string()
        } else {
            v.to_string()
        }
    };
    egui::ComboBox::from_label(label)
        .selected_text(shown(value))
        .show_ui(ui, |ui| {
            for o in options {
                ui.selectable_value(value, o.to_string(), shown(o));
            }
        })
        .response
}

fn drag(ui: &mut egui::Ui, label: &str, v: &mut u32) {
    ui.horizontal(|ui| {
        ui.add(egui::DragValue::new(v).range(0..=64));
        ui.label(label);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn form_checks_its_fields() {
        let mut f = NewSession {
            seed: "x".into(),
            ..Default::default()
        };
        assert!(f.request().unwrap_err().contains("seed"));
        f.seed = "12".into();
        let r = f.request().unwrap();
        assert_eq!(r.seed, Some(12));
        f.engine = EngineKind::Edit;
        assert!(f.request().unwrap_err().contains("motion"));
        assert_eq!(EngineKind::parse("edit"), Some(EngineKind::Edit));
        assert_eq!(EngineKind::parse("x"), None);
    }

    /// Retrieve's descriptor is picked in the form, among the engine's other options,
    /// and goes into the request; the default leaves it to the preset.
    #[test]
    fn retrieves_descriptor_is_chosen_in_the_form() {
        use egui_kittest::Harness;
        use egui_kittest::kittest::{NodeT, Queryable};

        let form = NewSession {
            engine: EngineKind::Retrieve,
            ..Default::default()
        };
        let mut h = Harness::new_ui_state(|ui, f: &mut NewSession| f.ui(ui, &[]), form);
        h.run();
        let descriptor = |f: &NewSession| match f.request().unwrap().options {
            Some(pb::create_session_request::Options::Retrieve(r)) => r.descriptor,
            other => panic!("{other:?}"),
        };
        assert_eq!(descriptor(h.state()), "", "the preset's by default");
        for want in ["lma", "motion"] {
            h.get_by_label("descriptor").click();
            h.run();
            h.get_by_label(want).click();
            h.run();
            assert_eq!(descriptor(h.state()), want);
        }
        // The normalisation scales only "lma": not to be set for "motion".
        assert!(
            h.get_by_label("normalisation")
                .accesskit_node()
                .is_disabled()
        );
        // Other engines have no descriptor.
        h.state_mut().engine = EngineKind::Generate;
        h.run();
        assert!(h.query_by_label("descriptor").is_none());
    }
}
