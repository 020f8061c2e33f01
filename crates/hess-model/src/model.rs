//! The whole bus: vehicle, battery, supercapacitor and cost model built from one
//! validated [`HessParams`].

use crate::params::{HessParams, ParamError};
use crate::{BatteryPack, CostModel, SupercapPack, Vehicle};

/// A validated bus with its HESS; cheap to clone and share.
#[derive(Debug, Clone, PartialEq)]
pub struct BusModel {
    params: HessParams,
    /// Longitudinal dynamics.
    pub vehicle: Vehicle,
    /// Battery pack.
    pub battery: BatteryPack,
    /// Supercapacitor pack.
    pub supercap: SupercapPack,
    /// Prices of aging, losses and penalties.
    pub cost: CostModel,
}

impl BusModel {
    /// Validates `params` and builds every component.
    pub fn new(params: HessParams) -> Result<Self, ParamError> {
        params.validate()?;
        let battery = BatteryPack::new(params.battery.clone())?;
        let cost = CostModel::new(
            params.cost.clone(),
            battery.capacity_ah(),
            params.battery.cell_capacity_ah,
            params.battery.strings_parallel,
        );
        Ok(Self {
            vehicle: Vehicle::new(params.vehicle.clone())?,
            supercap: SupercapPack::new(params.supercap.clone())?,
            battery,
            cost,
            params,
        })
    }

    /// The parameters it was built from.
    pub fn params(&self) -> &HessParams {
        &self.params
    }

    /// The supercapacitor's soft SOC window (penalised outside), fractions.
    pub fn sc_soft_window(&self) -> (f64, f64) {
        (
            self.params.cost.sc_soft_soc_min,
            self.params.cost.sc_soft_soc_max,
        )
    }

    /// The battery's SOC window, fractions.
    pub fn bat_window(&self) -> (f64, f64) {
        (self.params.battery.soc_min, self.params.battery.soc_max)
    }
}

impl Default for BusModel {
    fn default() -> Self {
        // The defaults are checked by `params::tests`; building them cannot fail.
        Self::new(HessParams::default()).expect("default parameters are valid")
    }
}
