//! The plant catalog ([`PlantCatalog`]): what a plant service serves and
//! what a process can run — the presets, the unseen-plant suite, and any
//! [`PlantEntry`] of a library user. A spec is resolved in it by
//! [`crate::scenario::resolve`] and run in process by [`crate::sim`].

use super::{ModelDescription, PlantEntry};
use crate::error::FieldError;
use crate::scenario::presets::{all_scenarios, scenario};

/// The models a plant service simulates (and a process can run): the
/// presets, the unseen-plant suite, and any [`PlantEntry`] of a library user.
///
/// A preset's name always means the preset: a run of it is bit-identical to
/// `aic simulate`. Any other name is resolved from its entry's description
/// with the default controller ([`crate::scenario::RunSpec::resolve_model`]), on both sides
/// of the bus, so the controller and the plant agree on every value.
#[derive(Clone, Debug, Default)]
pub struct PlantCatalog {
    presets: bool,
    entries: Vec<PlantEntry>,
}

impl PlantCatalog {
    /// SIMO, MIMO and VSM (what `aic plant` serves by default).
    pub fn presets() -> Self {
        Self {
            presets: true,
            entries: Vec::new(),
        }
    }

    /// No model yet: add yours with [`Self::with`].
    pub fn empty() -> Self {
        Self::default()
    }

    /// The catalog with the unseen-plant suite's six models added.
    pub fn with_suite(self) -> Self {
        super::suite::suite().into_iter().fold(self, |c, e| {
            c.with(e).expect("the suite's entries are valid")
        })
    }

    /// The catalog with `entry` added; refused (naming the field) when its
    /// description is invalid, it does not match its plant, or its name is
    /// taken (by a preset or by another entry).
    pub fn with(mut self, entry: PlantEntry) -> Result<Self, FieldError> {
        entry.validate()?;
        let name = &entry.model.name;
        if scenario(name).is_some() || self.entries.iter().any(|e| &e.model.name == name) {
            return Err(FieldError::new(
                "name",
                format!("`{name}` is already a model of this catalog (or a preset's name)"),
            ));
        }
        self.entries.push(entry);
        Ok(self)
    }

    /// Every model's description, presets first: what the plant advertises.
    pub fn models(&self) -> Vec<ModelDescription> {
        let presets = match self.presets {
            true => all_scenarios(),
            false => Vec::new(),
        };
        presets
            .iter()
            .map(ModelDescription::of_scenario)
            .chain(self.entries.iter().map(|e| e.model.clone()))
            .collect()
    }

    /// Whether no model is in the catalog.
    pub fn is_empty(&self) -> bool {
        !self.presets && self.entries.is_empty()
    }

    /// Whether the presets are in the catalog.
    pub fn serves_presets(&self) -> bool {
        self.presets
    }

    /// The entry of a library user's (or the suite's) model by name.
    pub fn entry(&self, name: &str) -> Option<&PlantEntry> {
        self.entries.iter().find(|e| e.model.name == name)
    }

    /// The names of the entries (the presets' are [`crate::scenario::SCENARIO_NAMES`]).
    pub fn entry_names(&self) -> Vec<&str> {
        self.entries.iter().map(|e| e.model.name.as_str()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::RunSpec;
    use crate::sim::SimError;

    #[test]
    fn a_catalog_serves_presets_suite_and_its_own_entries() {
        let catalog = PlantCatalog::presets().with_suite();
        let names: Vec<String> = catalog.models().into_iter().map(|m| m.name).collect();
        assert_eq!(&names[..4], ["simo", "mimo", "vsm", "vanderpol"]);
        assert_eq!(names.len(), 9);
        // A preset's name is the preset, to the bit.
        let spec = RunSpec::new("simo", 0.8, 0.7, 5);
        let (run, _) = catalog.simulate(&spec).unwrap();
        assert_eq!(run, spec.resolve().unwrap());
        let alone = crate::sim::simulate(&run).unwrap();
        assert_eq!(
            catalog.simulate(&spec).unwrap().1.trajectory.digest(),
            alone.trajectory.digest()
        );
        // A suite model runs with the default controller, as `aic suite` runs it.
        let spec = RunSpec::new("chain3", 0.8, 0.7, 1);
        let (run, result) = catalog.simulate(&spec).unwrap();
        assert_eq!(
            run.scenario.plant,
            crate::plants::PlantModel::Advertised { n_x: 3, n_u: 1 }
        );
        let entry = crate::model::suite::suite()
            .into_iter()
            .find(|e| e.model.name == "chain3")
            .unwrap();
        let suite_run = crate::suite::run_default(&entry, 0.8, 0.7, 1).unwrap();
        assert_eq!(result.trajectory.digest(), suite_run.trajectory.digest());
        // The built-in simulator cannot run it on its own.
        assert!(matches!(
            crate::sim::simulate(&run),
            Err(SimError::NoSimulator(name)) if name == "chain3"
        ));
    }

    #[test]
    fn a_catalog_refuses_what_it_cannot_serve() {
        let entry = crate::model::suite::suite().remove(0);
        let catalog = PlantCatalog::empty().with(entry.clone()).unwrap();
        assert_eq!(
            catalog.clone().with(entry.clone()).unwrap_err().field,
            "name"
        );
        let mut as_preset = entry.clone();
        as_preset.model.name = "simo".into();
        assert_eq!(
            PlantCatalog::empty().with(as_preset).unwrap_err().field,
            "name"
        );
        let mut wrong_size = entry.clone();
        wrong_size.model.n_u = 2;
        wrong_size.model.r = vec![1.0, 1.0];
        assert_eq!(
            PlantCatalog::empty().with(wrong_size).unwrap_err().field,
            "n_x"
        );
        let Err(err) = catalog.resolve(&RunSpec::new("simo", 1.0, 1.0, 0)) else {
            panic!("a catalog without presets resolved `simo`")
        };
        assert_eq!(err.field, "scenario");
        assert!(err.reason.contains("known here: vanderpol"), "{err}");
        assert!(!catalog.is_empty() && PlantCatalog::empty().is_empty());
    }
}
