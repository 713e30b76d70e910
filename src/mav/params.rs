//! Parameters: read, set and verify over the parameter protocol
//! (<https://mavlink.io/en/services/parameter.html>), and the two parameter file formats:
//! QGroundControl (`.params`: `vehicle-id<TAB>component-id<TAB>NAME<TAB>value<TAB>MAV_PARAM_TYPE`)
//! and Mission Planner (`.parm`: `NAME,value` or `NAME value`). `#` starts a comment in both.

use std::path::Path;
use std::time::Duration;

use super::dialect::{MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA};
use super::link::{Link, LinkError};
use super::{MavMessage, ParamEncoding};

/// Errors of the parameter protocol and files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ParamError {
    /// No PARAM_VALUE answered a read (the parameter may not exist: firmwares stay silent).
    #[error("parameter {0}: no answer (missing on this autopilot?)")]
    NoAnswer(String),
    /// The value read back after a set differs from the one sent.
    #[error("parameter {name}: set to {wanted} but the autopilot reports {actual}")]
    NotVerified {
        /// Parameter name.
        name: String,
        /// What we sent.
        wanted: f64,
        /// What came back.
        actual: f64,
    },
    /// A name longer than 16 characters cannot exist.
    #[error("parameter name {0:?} is longer than 16 characters")]
    BadName(String),
    /// A parameter file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A line of a parameter file is malformed.
    #[error("{path}:{line}: {reason}")]
    Syntax {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Some parameters of a file are missing on the autopilot: nothing was applied.
    #[error("not applied: the autopilot lacks {0:?}")]
    Missing(Vec<String>),
    /// Applying stopped part way: the report says exactly what was and was not set.
    #[error("file applied only partly: set {applied:?}, failed {failed:?}")]
    PartlyApplied {
        /// Parameters set and verified.
        applied: Vec<String>,
        /// Parameters that failed, with the reason.
        failed: Vec<(String, String)>,
    },
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// Is this an integer parameter type?
pub fn is_int(t: MavParamType) -> bool {
    !matches!(
        t,
        MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64
    )
}

/// The numeric value carried by PARAM_VALUE.param_value.
pub fn decode_value(raw: f32, t: MavParamType, enc: ParamEncoding) -> f64 {
    if !is_int(t) {
        return raw as f64;
    }
    match enc {
        ParamEncoding::CCast => raw as f64,
        ParamEncoding::Bytewise => {
            let b = raw.to_bits();
            match t {
                MavParamType::MAV_PARAM_TYPE_UINT8 => (b & 0xFF) as f64,
                MavParamType::MAV_PARAM_TYPE_INT8 => (b as u8 as i8) as f64,
                MavParamType::MAV_PARAM_TYPE_UINT16 => (b & 0xFFFF) as f64,
                MavParamType::MAV_PARAM_TYPE_INT16 => (b as u16 as i16) as f64,
                MavParamType::MAV_PARAM_TYPE_UINT32 => b as f64,
                _ => (b as i32) as f64,
            }
        }
    }
}

/// Pack a value into PARAM_SET.param_value.
pub fn encode_value(v: f64, t: MavParamType, enc: ParamEncoding) -> f32 {
    if !is_int(t) || enc == ParamEncoding::CCast {
        return v as f32;
    }
    let i = v.round() as i64;
    let bits = match t {
        MavParamType::MAV_PARAM_TYPE_UINT8 | MavParamType::MAV_PARAM_TYPE_INT8 => i as u8 as u32,
        MavParamType::MAV_PARAM_TYPE_UINT16 | MavParamType::MAV_PARAM_TYPE_INT16 => i as u16 as u32,
        _ => i as u32,
    };
    f32::from_bits(bits)
}

/// Two parameter values are the same when they agree to float precision.
pub fn same_value(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0)
}

/// A parameter as the autopilot reported it.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Name (at most 16 characters).
    pub name: String,
    /// Value (integers exactly, floats to f32 precision).
    pub value: f64,
    /// Declared type.
    pub param_type: MavParamType,
}

/// Reads and writes the parameters of one autopilot.
#[derive(Debug, Clone)]
pub struct ParamClient {
    link: Link,
    target: (u8, u8),
    encoding: ParamEncoding,
    /// Wait for a PARAM_VALUE per attempt (default 0.5 s).
    pub timeout: Duration,
    /// Attempts per read or set (default 3).
    pub attempts: u32,
}

fn name_bytes(name: &str) -> Result<[u8; 16], ParamError> {
    if name.len() > 16 || name.is_empty() {
        return Err(ParamError::BadName(name.to_owned()));
    }
    let mut b = [0u8; 16];
    b[..name.len()].copy_from_slice(name.as_bytes());
    Ok(b)
}

/// The name in a PARAM_* id field (NUL-terminated unless 16 characters long).
pub fn id_to_string(id: &[u8]) -> String {
    let end = id.iter().position(|&c| c == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

impl ParamClient {
    /// A client for `target` (system, component) over `link`.
    pub fn new(link: Link, target: (u8, u8), encoding: ParamEncoding) -> Self {
        Self {
            link,
            target,
            encoding,
            timeout: Duration::from_millis(500),
            attempts: 3,
        }
    }

    async fn await_value(
        &self,
        sub: &mut super::link::Subscription,
        name: &str,
    ) -> Result<Option<Param>, ParamError> {
        let enc = self.encoding;
        let target = self.target.0 as u32;
        match sub
            .recv_map(self.timeout, |r| match &r.frame.msg {
                MavMessage::PARAM_VALUE(p)
                    if r.frame.header.system_id == target
                        && id_to_string(&p.param_id[..]) == name =>
                {
                    Some(Param {
                        name: name.to_owned(),
                        value: decode_value(p.param_value, p.param_type, enc),
                        param_type: p.param_type,
                    })
                }
                _ => None,
            })
            .await
        {
            Ok(p) => Ok(Some(p)),
            Err(LinkError::Timeout(_)) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// Read one parameter by name (PARAM_REQUEST_READ, param_index -1).
    pub async fn read(&self, name: &str) -> Result<Param, ParamError> {
        let id = name_bytes(name)?;
        let mut sub = self.link.subscribe();
        for _ in 0..self.attempts.max(1) {
            self.link
                .send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: self.target.0,
                    target_component: self.target.1,
                    param_id: id.into(),
                }))
                .await?;
            if let Some(p) = self.await_value(&mut sub, name).await? {
                return Ok(p);
            }
        }
        Err(ParamError::NoAnswer(name.to_owned()))
    }

    /// Set a parameter and verify the PARAM_VALUE that answers it. The type is read first unless
    /// given (firmwares reject a PARAM_SET whose type differs from the parameter's).
    pub async fn set(
        &self,
        name: &str,
        value: f64,
        param_type: Option<MavParamType>,
    ) -> Result<Param, ParamError> {
        let id = name_bytes(name)?;
        let t = match param_type {
            Some(t) => t,
            None => self.read(name).await?.param_type,
        };
        let mut sub = self.link.subscribe();
        for _ in 0..self.attempts.max(1) {
            self.link
                .send(MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: encode_value(value, t, self.encoding),
                    target_system: self.target.0,
                    target_component: self.target.1,
                    param_id: id.into(),
                    param_type: t,
                }))
                .await?;
            if let Some(p) = self.await_value(&mut sub, name).await? {
                let wanted = if is_int(t) {
                    value.round()
                } else {
                    value as f32 as f64
                };
                if !same_value(p.value, wanted) {
                    return Err(ParamError::NotVerified {
                        name: name.to_owned(),
                        wanted,
                        actual: p.value,
                    });
                }
                return Ok(p);
            }
        }
        Err(ParamError::NoAnswer(name.to_owned()))
    }
}

/// One line of a parameter file.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamEntry {
    /// Name.
    pub name: String,
    /// Wanted value.
    pub value: f64,
    /// Type, where the file says it (QGC files do, Mission Planner files do not).
    pub param_type: Option<MavParamType>,
    /// 1-based line in the file.
    pub line: usize,
}

fn param_type_from_code(code: u32) -> Option<MavParamType> {
    use MavParamType::*;
    Some(match code {
        1 => MAV_PARAM_TYPE_UINT8,
        2 => MAV_PARAM_TYPE_INT8,
        3 => MAV_PARAM_TYPE_UINT16,
        4 => MAV_PARAM_TYPE_INT16,
        5 => MAV_PARAM_TYPE_UINT32,
        6 => MAV_PARAM_TYPE_INT32,
        9 => MAV_PARAM_TYPE_REAL32,
        _ => return None,
    })
}

/// Parse a parameter file; the format is told by its lines (tabs and 5 fields: QGC).
pub fn parse_file_text(path: &str, text: &str) -> Result<Vec<ParamEntry>, ParamError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let body = raw.split('#').next().unwrap_or("").trim();
        if body.is_empty() {
            continue;
        }
        let err = |reason: String| ParamError::Syntax {
            path: path.to_owned(),
            line,
            reason,
        };
        let fields: Vec<&str> = if body.contains('\t') {
            body.split('\t').map(str::trim).collect()
        } else if body.contains(',') {
            body.split(',').map(str::trim).collect()
        } else {
            body.split_whitespace().collect()
        };
        let (name, value, t) = match fields.as_slice() {
            [_, _, name, value, t] => {
                let code: u32 = t
                    .parse()
                    .map_err(|_| err(format!("bad MAV_PARAM_TYPE {t:?}")))?;
                let t = param_type_from_code(code)
                    .ok_or_else(|| err(format!("unsupported MAV_PARAM_TYPE {code}")))?;
                (*name, *value, Some(t))
            }
            [name, value] => (*name, *value, None),
            _ => {
                return Err(err(format!(
                    "expected NAME,VALUE or the 5 QGC fields, got {body:?}"
                )))
            }
        };
        let value: f64 = value
            .parse()
            .map_err(|_| err(format!("bad value {value:?} for {name}")))?;
        if name.is_empty() || name.len() > 16 {
            return Err(err(format!("bad parameter name {name:?}")));
        }
        out.push(ParamEntry {
            name: name.to_owned(),
            value,
            param_type: t,
            line,
        });
    }
    Ok(out)
}

/// Read and parse a parameter file.
pub fn load_file(path: &Path) -> Result<Vec<ParamEntry>, ParamError> {
    let text = std::fs::read_to_string(path).map_err(|source| ParamError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_file_text(&path.display().to_string(), &text)
}

/// A parameter whose value on the autopilot differs from the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// Name.
    pub name: String,
    /// The file's value.
    pub wanted: f64,
    /// The autopilot's value; `None` when it does not answer (missing parameter).
    pub actual: Option<f64>,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.actual {
            Some(a) => write!(
                f,
                "{}: the autopilot has {}, the file wants {}",
                self.name, a, self.wanted
            ),
            None => write!(
                f,
                "{}: missing on the autopilot (file {})",
                self.name, self.wanted
            ),
        }
    }
}

/// Compare a file with the autopilot; returns the mismatches (empty: all match).
pub async fn check(
    client: &ParamClient,
    entries: &[ParamEntry],
) -> Result<Vec<Mismatch>, ParamError> {
    let mut out = Vec::new();
    for e in entries {
        match client.read(&e.name).await {
            Ok(p) if same_value(p.value, e.value) => {}
            Ok(p) => out.push(Mismatch {
                name: e.name.clone(),
                wanted: e.value,
                actual: Some(p.value),
            }),
            Err(ParamError::NoAnswer(_)) => out.push(Mismatch {
                name: e.name.clone(),
                wanted: e.value,
                actual: None,
            }),
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// What [`apply`] did.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ApplyReport {
    /// Parameters changed and verified.
    pub changed: Vec<String>,
    /// Parameters that already had the file's value.
    pub unchanged: Vec<String>,
}

/// Apply a file: check every parameter first and refuse (setting nothing) if any is missing; then
/// set and verify each mismatch. A failure part way returns [`ParamError::PartlyApplied`] naming
/// what was set and what was not, so a file is never applied partly without saying so.
pub async fn apply(
    client: &ParamClient,
    entries: &[ParamEntry],
) -> Result<ApplyReport, ParamError> {
    let mismatches = check(client, entries).await?;
    let missing: Vec<String> = mismatches
        .iter()
        .filter(|m| m.actual.is_none())
        .map(|m| m.name.clone())
        .collect();
    if !missing.is_empty() {
        return Err(ParamError::Missing(missing));
    }
    let mut report = ApplyReport::default();
    let mut failed = Vec::new();
    for e in entries {
        if !mismatches.iter().any(|m| m.name == e.name) {
            report.unchanged.push(e.name.clone());
            continue;
        }
        match client.set(&e.name, e.value, e.param_type).await {
            Ok(_) => report.changed.push(e.name.clone()),
            Err(err) => failed.push((e.name.clone(), err.to_string())),
        }
    }
    if !failed.is_empty() {
        return Err(ParamError::PartlyApplied {
            applied: report.changed,
            failed,
        });
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mismatch_reads_as_a_sentence() {
        let m = |actual| Mismatch {
            name: "MPC_XY_P".into(),
            wanted: 1.8,
            actual,
        };
        assert_eq!(
            m(Some(0.95)).to_string(),
            "MPC_XY_P: the autopilot has 0.95, the file wants 1.8"
        );
        assert_eq!(
            m(None).to_string(),
            "MPC_XY_P: missing on the autopilot (file 1.8)"
        );
    }

    #[test]
    fn bytewise_and_ccast_round_trip() {
        let t = MavParamType::MAV_PARAM_TYPE_INT32;
        let raw = encode_value(4.0, t, ParamEncoding::Bytewise);
        assert_eq!(raw.to_bits(), 4);
        assert_eq!(decode_value(raw, t, ParamEncoding::Bytewise), 4.0);
        assert_eq!(encode_value(4.0, t, ParamEncoding::CCast), 4.0);
        let neg = encode_value(-1.0, t, ParamEncoding::Bytewise);
        assert_eq!(decode_value(neg, t, ParamEncoding::Bytewise), -1.0);
        let f = MavParamType::MAV_PARAM_TYPE_REAL32;
        assert_eq!(decode_value(0.5, f, ParamEncoding::Bytewise), 0.5);
    }

    #[test]
    fn parses_both_formats() {
        let qgc = "# comment\n1\t1\tCOM_OF_LOSS_T\t0.5\t9\n1\t1\tCOM_OBL_RC_ACT\t4\t6 # land\n";
        let e = parse_file_text("x.params", qgc).unwrap();
        assert_eq!(e.len(), 2);
        assert_eq!(e[1].param_type, Some(MavParamType::MAV_PARAM_TYPE_INT32));
        assert_eq!(e[1].line, 3);
        let mp = "# c\nGUID_TIMEOUT,1\nFENCE_ENABLE 1  # why\n";
        let e = parse_file_text("x.parm", mp).unwrap();
        assert_eq!((e[0].name.as_str(), e[0].value), ("GUID_TIMEOUT", 1.0));
        assert_eq!(e[1].param_type, None);
        let bad = parse_file_text("b.parm", "ONLYNAME\n").unwrap_err();
        assert!(bad.to_string().contains("b.parm:1"), "{bad}");
        assert!(parse_file_text("b.parm", "X,abc\n").is_err());
    }
}
