//! The simulated autopilot's parameter table: the parameters the sim acts on, with each
//! firmware's names, types and defaults. A parameter not in the table does not exist: reads and
//! sets of it get no answer, as on the real firmware.

use crate::mav::dialect::MavParamType;
use crate::mav::Flavour;

/// One parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParam {
    /// Name.
    pub name: &'static str,
    /// Value.
    pub value: f64,
    /// Type.
    pub param_type: MavParamType,
}

/// Ordered parameter table (index = position).
#[derive(Debug, Clone)]
pub struct ParamTable {
    params: Vec<SimParam>,
}

const I32: MavParamType = MavParamType::MAV_PARAM_TYPE_INT32;
const I16: MavParamType = MavParamType::MAV_PARAM_TYPE_INT16;
const I8: MavParamType = MavParamType::MAV_PARAM_TYPE_INT8;
const F32: MavParamType = MavParamType::MAV_PARAM_TYPE_REAL32;

impl ParamTable {
    /// The defaults of a flavour (PX4 v1.16 / ArduCopter 4.5 defaults).
    pub fn defaults(flavour: Flavour) -> Self {
        let p = |name, value, param_type| SimParam {
            name,
            value,
            param_type,
        };
        let params = match flavour {
            Flavour::Px4 => vec![
                p("COM_OF_LOSS_T", 1.0, F32),
                p("COM_OBL_RC_ACT", 0.0, I32),
                p("COM_DISARM_LAND", 2.0, F32),
                p("COM_DISARM_PRFLT", 10.0, F32),
                p("GF_ACTION", 1.0, I32),
                p("GF_MAX_HOR_DIST", 0.0, F32),
                p("GF_MAX_VER_DIST", 0.0, F32),
                p("MIS_TAKEOFF_ALT", 2.5, F32),
                p("MPC_XY_VEL_MAX", 12.0, F32),
                p("MPC_Z_VEL_MAX_UP", 3.0, F32),
                p("MPC_Z_VEL_MAX_DN", 1.5, F32),
                p("MPC_ACC_HOR_MAX", 5.0, F32),
                p("MPC_TILTMAX_AIR", 45.0, F32),
                p("MPC_TKO_SPEED", 1.5, F32),
                p("MPC_XY_P", 0.95, F32),
                p("MPC_Z_P", 1.0, F32),
                p("MPC_XY_VEL_P_ACC", 1.8, F32),
                p("MPC_XY_VEL_D_ACC", 0.2, F32),
                p("MPC_Z_VEL_P_ACC", 4.0, F32),
                p("MPC_LAND_SPEED", 0.7, F32),
                p("BAT_LOW_THR", 0.15, F32),
                p("MAV_SYS_ID", 1.0, I32),
                // Estimator sources (sim::vision): external vision off, GNSS on.
                p("EKF2_EV_CTRL", 0.0, I32),
                p("EKF2_HGT_REF", 1.0, I32),
                p("EKF2_GPS_CTRL", 7.0, I32),
                p("EKF2_EV_DELAY", 0.0, F32),
                p("EKF2_EVP_NOISE", 0.1, F32),
            ],
            Flavour::ArduPilot => vec![
                p("GUID_TIMEOUT", 3.0, F32),
                p("GUID_OPTIONS", 0.0, I32),
                p("FS_GCS_ENABLE", 0.0, I8),
                p("FS_GCS_TIMEOUT", 5.0, F32),
                p("SYSID_MYGCS", 255.0, I16),
                p("WP_YAW_BEHAVIOR", 2.0, I8),
                p("WPNAV_ACCEL_Z", 100.0, F32),
                p("PSC_JERK_Z", 5.0, F32),
                p("PSC_JERK_XY", 5.0, F32),
                p("PSC_POSXY_P", 1.0, F32),
                p("PSC_VELXY_P", 2.0, F32),
                p("PSC_POSZ_P", 1.0, F32),
                p("PSC_VELZ_P", 5.0, F32),
                p("FENCE_ENABLE", 0.0, I8),
                p("FENCE_TYPE", 7.0, I8),
                p("FENCE_ACTION", 1.0, I8),
                p("FENCE_RADIUS", 300.0, F32),
                p("FENCE_ALT_MAX", 100.0, F32),
                p("FENCE_MARGIN", 2.0, F32),
                p("DISARM_DELAY", 10.0, I8),
                p("LAND_SPEED", 50.0, I16),
                p("PILOT_SPEED_UP", 250.0, I16),
                p("WPNAV_SPEED", 1000.0, F32),
                p("WPNAV_SPEED_UP", 250.0, F32),
                p("WPNAV_SPEED_DN", 150.0, F32),
                p("WPNAV_ACCEL", 250.0, F32),
                p("ANGLE_MAX", 3000.0, I16),
                p("ARMING_CHECK", 1.0, I32),
                p("BATT_LOW_VOLT", 14.0, F32),
                p("SYSID_THISMAV", 1.0, I16),
                // Estimator sources (sim::vision): no visual odometry, GPS and baro.
                p("VISO_TYPE", 0.0, I8),
                p("VISO_POS_M_NSE", 0.2, F32),
                p("EK3_SRC1_POSXY", 3.0, I8),
                p("EK3_SRC1_VELXY", 3.0, I8),
                p("EK3_SRC1_POSZ", 1.0, I8),
                p("EK3_SRC1_VELZ", 3.0, I8),
                p("EK3_SRC1_YAW", 1.0, I8),
            ],
        };
        Self { params }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True if empty (never, for the built-in tables).
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Parameter by index.
    pub fn by_index(&self, i: usize) -> Option<&SimParam> {
        self.params.get(i)
    }

    /// Index and parameter by name.
    pub fn find(&self, name: &str) -> Option<(usize, &SimParam)> {
        self.params.iter().enumerate().find(|(_, p)| p.name == name)
    }

    /// Value by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.find(name).map(|(_, p)| p.value)
    }

    /// Value by name, or a default if the table has no such parameter.
    pub fn get_or(&self, name: &str, default: f64) -> f64 {
        self.get(name).unwrap_or(default)
    }

    /// Set by name; integer types are rounded. Returns false if there is no such parameter.
    pub fn set(&mut self, name: &str, value: f64) -> bool {
        match self.params.iter_mut().find(|p| p.name == name) {
            Some(p) => {
                p.value = if crate::mav::params::is_int(p.param_type) {
                    value.round()
                } else {
                    value as f32 as f64
                };
                true
            }
            None => false,
        }
    }
}
