//! The run dashboard of a scenario ([`EntityNames::dashboard`]), built a tab
//! at a time: tracking, control and links, learning, the error plane and
//! the value surface, the summary. Each builder names the panels of one
//! part of the run and the signals they draw.

use super::super::PALETTE;
use super::{lines, series, Dashboard, EntityNames, Panel, Series, SeriesId, Tab, GREY};

impl EntityNames {
    /// The run dashboard of this scenario.
    pub fn dashboard(&self) -> Dashboard {
        let mut tabs = vec![
            Tab {
                name: "Tracking".into(),
                panels: self.tracking_panels(),
            },
            Tab {
                name: "Control and links".into(),
                panels: self.control_panels(),
            },
        ];
        if self.learns() {
            tabs.push(Tab {
                name: "Learning".into(),
                panels: self.learning_panels(),
            });
        }
        if self.states.len() >= 2 {
            tabs.push(Tab {
                name: match self.learns() {
                    true => "Error plane and value",
                    false => "Error plane",
                }
                .into(),
                panels: self.plane_panels(),
            });
        }
        tabs.push(Tab {
            name: "Summary".into(),
            panels: self.summary_panels(),
        });
        Dashboard {
            name: self.scenario.clone(),
            application_id: self.application_id(),
            tabs,
        }
    }

    /// Per state, the plant's state, its reference and the controller's
    /// views of it; then the tracking errors.
    fn tracking_panels(&self) -> Vec<Panel> {
        let palette = PALETTE;
        let n_x = self.states.len();
        let mut tracking: Vec<Panel> = (0..n_x)
            .map(|i| {
                let s = &self.states[i];
                let c = palette[i % palette.len()];
                let light = [c[0] / 2 + 100, c[1] / 2 + 100, c[2] / 2 + 100];
                // Drawn in this order: the plant's state and its
                // reference over the controller's views of it.
                lines(
                    &format!("{s} and its reference"),
                    vec![
                        Series::new(
                            self.tracking_controller_view(i),
                            format!("{s} as the controller saw it"),
                            light,
                            1.0,
                        ),
                        Series::new(
                            self.tracking_present_estimate(i),
                            format!("{s} estimated at the present step"),
                            palette[(i + 4) % palette.len()],
                            1.0,
                        ),
                        Series::new(self.tracking_actual(i), format!("{s} (plant)"), c, 2.0),
                        Series::new(
                            self.tracking_reference(i),
                            format!("{s}_d (reference)"),
                            GREY,
                            1.5,
                        ),
                    ],
                )
            })
            .collect();
        tracking.push(lines(
            "Tracking errors x − x_d",
            (0..n_x)
                .map(|i| {
                    let s = &self.states[i];
                    let c = palette[i % palette.len()];
                    Series::new(self.error(i), format!("e_{s} = {s} − {s}_d"), c, 1.5)
                })
                .collect(),
        ));
        tracking
    }

    /// Per input, the command computed and the one applied; then what the
    /// links did.
    fn control_panels(&self) -> Vec<Panel> {
        let palette = PALETTE;
        let mut control: Vec<Panel> = (0..self.inputs.len())
            .map(|j| {
                let u = &self.inputs[j];
                let c = palette[(j + 3) % palette.len()];
                lines(
                    &format!("{u}: computed and applied"),
                    vec![
                        Series::new(self.control_computed(j), format!("{u} computed"), c, 1.5),
                        Series::new(self.control_applied(j), format!("{u} applied"), GREY, 1.0),
                    ],
                )
            })
            .collect();
        control.push(self.links_panel());
        control
    }

    /// The links' dropouts, delays and loss bursts.
    fn links_panel(&self) -> Panel {
        // The values (delays, bursts' lengths) first, small, so that the
        // dropouts' levels drawn over them stay visible where a burst of
        // one or two steps sits on them.
        lines(
            "Dropouts (sensor, actuator, missing command), delays and loss bursts (steps)",
            vec![
                Series::points(
                    self.links_sensor_delay(),
                    "sensor sample delay (steps)",
                    [44, 160, 44],
                    1.5,
                ),
                Series::points(
                    self.links_actuator_delay(),
                    "command delay (steps)",
                    [140, 86, 75],
                    1.5,
                ),
                Series::points(
                    self.links_sensor_burst(),
                    "sensor loss burst (steps)",
                    [23, 190, 207],
                    1.5,
                ),
                Series::points(
                    self.links_actuator_burst(),
                    "actuator loss burst (steps)",
                    [188, 80, 200],
                    1.5,
                ),
                Series::points(
                    self.links_state_estimated(),
                    "state estimated",
                    [31, 119, 180],
                    2.0,
                ),
                Series::points(
                    self.links_sensor_dropped(),
                    "sensor sample lost",
                    [214, 39, 40],
                    2.0,
                ),
                Series::points(
                    self.links_actuator_dropped(),
                    "command not applied",
                    [255, 127, 14],
                    2.0,
                ),
                Series::points(
                    self.links_command_missing(),
                    "command never arrived",
                    [148, 103, 189],
                    2.0,
                ),
            ],
        )
    }

    /// The critic's, the actor's and the identifier's learning signals.
    fn learning_panels(&self) -> Vec<Panel> {
        let palette = PALETTE;
        let n_x = self.states.len();
        let one = |name: &str, id: SeriesId, legend: &str, color: [u8; 3], width: f32| {
            lines(name, vec![Series::new(id, legend, color, width)])
        };
        vec![
            one(
                "Critic TD error δ",
                self.critic_td_error(),
                "δ",
                palette[3],
                1.0,
            ),
            one(
                "Estimated value V̂(ê)",
                self.critic_value(),
                "V̂(ê)",
                palette[0],
                1.5,
            ),
            lines(
                "Critic weights",
                (0..self.critic_weights.len())
                    .map(|k| {
                        let w = &self.critic_weights[k];
                        Series::new(self.critic_weight(k), w, palette[k % palette.len()], 1.5)
                    })
                    .collect(),
            ),
            one(
                "Actor objective J_a",
                self.actor_objective(),
                "J_a",
                palette[4],
                1.0,
            ),
            one(
                "Mean actor gradient",
                self.actor_gradient_mean(),
                "mean ∂J_a/∂W",
                palette[5],
                1.0,
            ),
            lines(
                "Identifier error x − x̂",
                (0..n_x)
                    .map(|i| {
                        let s = &self.states[i];
                        let c = palette[i % palette.len()];
                        Series::new(self.identifier_error(i), format!("x̃_{s}"), c, 1.0)
                    })
                    .collect(),
            ),
            one(
                "Identifier alignment cos(ĝ, g)",
                self.identifier_alignment(),
                "cos(ĝ, g)",
                palette[2],
                1.5,
            ),
        ]
    }

    /// The error plane's path and, for a law that learns one, the value
    /// surface (shown for two states or more).
    fn plane_panels(&self) -> Vec<Panel> {
        let mut panels = vec![Panel::Spatial2d {
            name: "Error trajectory (e₁, e₂)".into(),
            origin: self.error_plane(),
        }];
        if self.learns() {
            panels.push(Panel::Spatial3d {
                name: "Value surface V̂ over (e₁, e₂)".into(),
                origin: self.value_surface(),
            });
        }
        panels
    }

    /// The run's summary, its final metrics and its events.
    fn summary_panels(&self) -> Vec<Panel> {
        vec![
            Panel::Text {
                name: "Run summary".into(),
                origin: self.summary(),
            },
            series("Final metrics", &self.metric_group()),
            Panel::TextLog {
                name: "Events".into(),
                origin: self.events(),
            },
        ]
    }
}
