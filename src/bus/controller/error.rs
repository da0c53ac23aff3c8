//! Why a run did not start: each step of a start (resolution, plant choice,
//! the observers, the request) has its own cases, so that the REST API can
//! answer each with its status.

use crate::bus::session::BusError;
use crate::error::FieldError;
use crate::observe::ObserverError;

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("no plant service is alive on prefix `{0}`")]
    NoPlant(String),
    #[error("plant `{0}` is not alive")]
    PlantNotAlive(String),
    /// The spec (checked here, or by the plant) has a bad field.
    #[error(transparent)]
    Rejected(#[from] FieldError),
    #[error("plant `{plant}` does not simulate model `{model}` (it has: {known})")]
    UnknownModel {
        plant: String,
        model: String,
        known: String,
    },
    #[error(
        "unknown scenario `{model}`: no alive plant advertises it (they have: {known}; \
         the presets are simo, mimo, vsm)"
    )]
    NoPlantWithModel { model: String, known: String },
    /// Every plant that could take the run refused it for its load.
    #[error("every plant that simulates the model is at capacity ({0})")]
    Busy(String),
    /// Another run has the id: one of this service's that has not ended, or
    /// one an observer keeps (its folder in the runs folder).
    #[error("run `{0}` exists already")]
    Duplicate(String),
    /// An observer could not take the run on (e.g. its files cannot be written).
    #[error("the {observer} cannot take the run on: {source}")]
    Observer {
        observer: &'static str,
        #[source]
        source: ObserverError,
    },
    /// A kind no built-in law has, and no controller service on the bus offers.
    #[error(
        "no controller service on prefix `{prefix}` serves kind `{kind}` (the built-in ones \
         are {built}; served: {served})"
    )]
    NoServedKind {
        kind: String,
        prefix: String,
        built: String,
        served: String,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The bus failed while handing the run's law to the controller
    /// service that serves its kind.
    #[error("{source}")]
    LawFailed {
        controller: String,
        source: BusError,
    },
    /// The bus failed while asking `plant` to take the run (it went away,
    /// or did not answer in time).
    #[error("{source}")]
    PlantFailed { plant: String, source: BusError },
}
