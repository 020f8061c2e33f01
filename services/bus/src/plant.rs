//! The virtual HESS of one bus. It is the same plant the in-process simulation
//! uses (`ems-plant`), so a trip against the cloud and a simulation of it are
//! priced by one piece of code; `ems-plant` needs only the physics and the
//! onboard controller's types, never the solver.

pub use ems_plant::{settle, Plant, PlantState, StepRecord, TripCost};
