//! The inference backend: ONNX Runtime (a dlopen'ed `libonnxruntime.so`) or tract (pure Rust),
//! both behind the `ort` crate's API.
//!
//! `ort` runs on one `OrtApi` table per process (`ort::set_api`, NOTES.md): the first decoder
//! loaded in a process fixes the backend, and asking for the other one later is refused with
//! [`BackendError::Conflict`]. Tests and benchmarks that compare both run each in its own process.
//!
//! Where ONNX Runtime is looked for, in order ([`BackendChoice::Auto`]):
//! 1. an explicit path (`--onnxruntime PATH`, [`BackendChoice::OnnxRuntime`]);
//! 2. the `ORT_DYLIB_PATH` environment variable;
//! 3. the system library path (`libonnxruntime.so`, as `dlopen` finds it).
//!
//! If none loads, `Auto` falls back to tract; an explicit `OnnxRuntime` choice fails instead. The
//! choice is logged (`tracing`, level info).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;

/// Which backend to use.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum BackendChoice {
    /// ONNX Runtime if it can be found (`ORT_DYLIB_PATH`, then the system path), else tract.
    #[default]
    Auto,
    /// ONNX Runtime from this library file, or (with `None`) from `ORT_DYLIB_PATH` / the system path.
    OnnxRuntime(Option<PathBuf>),
    /// tract, the pure-Rust backend (always available).
    Tract,
}

/// The backend a process ended up with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BackendKind {
    /// ONNX Runtime, with the library it was loaded from and its version string.
    OnnxRuntime {
        /// The library file (or name) given to `dlopen`.
        library: String,
        /// What `GetVersionString` returned.
        version: String,
    },
    /// tract.
    Tract,
}

impl BackendKind {
    /// Short name: `onnxruntime` or `tract`.
    pub fn name(&self) -> &'static str {
        match self {
            BackendKind::OnnxRuntime { .. } => "onnxruntime",
            BackendKind::Tract => "tract",
        }
    }
}

impl std::fmt::Display for BackendKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BackendKind::OnnxRuntime { library, version } => {
                write!(f, "onnxruntime {version} ({library})")
            }
            BackendKind::Tract => write!(f, "tract"),
        }
    }
}

/// Why no backend could be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BackendError {
    /// The ONNX Runtime library could not be loaded or is too old.
    #[error("ONNX Runtime library {library}: {problem}")]
    OnnxRuntime {
        /// The library file or name.
        library: String,
        /// What went wrong.
        problem: String,
    },
    /// This process already uses the other backend.
    #[error("this process already uses the {active} backend; {requested} cannot be used in the same process (ort holds one API table per process)")]
    Conflict {
        /// The active backend.
        active: String,
        /// The requested one.
        requested: String,
    },
    /// `ort` refused to build its environment.
    #[error("ort environment: {0}")]
    Environment(String),
}

struct Active {
    kind: BackendKind,
    env: Environment,
}

static ACTIVE: OnceLock<Active> = OnceLock::new();
static INIT: Mutex<()> = Mutex::new(());

/// The backend of this process, if one was set up.
pub fn active_backend() -> Option<BackendKind> {
    ACTIVE.get().map(|a| a.kind.clone())
}

/// Sets up the backend for this process once (later calls return the same one, or a conflict),
/// and returns it with the `ort` environment.
pub fn ensure_backend(choice: &BackendChoice) -> Result<(BackendKind, Environment), BackendError> {
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(a) = ACTIVE.get() {
        let ok = matches!(
            (choice, &a.kind),
            (BackendChoice::Auto, _)
                | (BackendChoice::Tract, BackendKind::Tract)
                | (
                    BackendChoice::OnnxRuntime(_),
                    BackendKind::OnnxRuntime { .. }
                )
        );
        if !ok {
            return Err(BackendError::Conflict {
                active: a.kind.to_string(),
                requested: match choice {
                    BackendChoice::Tract => "tract".into(),
                    _ => "onnxruntime".into(),
                },
            });
        }
        return Ok((a.kind.clone(), a.env.clone()));
    }
    let kind = match choice {
        BackendChoice::Tract => set_tract(),
        BackendChoice::OnnxRuntime(Some(p)) => set_onnxruntime(&[p.display().to_string()])?,
        BackendChoice::OnnxRuntime(None) => set_onnxruntime(&default_candidates())?,
        BackendChoice::Auto => match set_onnxruntime(&default_candidates()) {
            Ok(k) => k,
            Err(e) => {
                tracing::info!("ONNX Runtime not available ({e}); falling back to tract");
                set_tract()
            }
        },
    };
    tracing::info!("decoder backend: {kind}");
    let env = ort::init()
        .with_name("swarmsign")
        .build()
        .map_err(|e| BackendError::Environment(e.to_string()))?;
    let active = Active { kind, env };
    let out = (active.kind.clone(), active.env.clone());
    let _ = ACTIVE.set(active);
    Ok(out)
}

fn default_candidates() -> Vec<String> {
    let mut c = Vec::new();
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH") {
        if !p.is_empty() {
            c.push(p);
        }
    }
    c.push(format!(
        "{}onnxruntime{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    c
}

fn set_tract() -> BackendKind {
    ort::set_api(ort_tract::api());
    BackendKind::Tract
}

/// Tries each candidate library in turn; sets the API from the first that loads.
fn set_onnxruntime(candidates: &[String]) -> Result<BackendKind, BackendError> {
    let mut last = None;
    for lib in candidates {
        match load_api(lib) {
            Ok((api, version)) => {
                ort::set_api(api);
                return Ok(BackendKind::OnnxRuntime {
                    library: lib.clone(),
                    version,
                });
            }
            Err(e) => {
                tracing::debug!("{e}");
                last = Some(e);
            }
        }
    }
    Err(last.unwrap_or(BackendError::OnnxRuntime {
        library: "(none)".into(),
        problem: "no candidate library".into(),
    }))
}

fn load_api(lib: &str) -> Result<(ort_sys::OrtApi, String), BackendError> {
    let err = |problem: String| BackendError::OnnxRuntime {
        library: lib.to_string(),
        problem,
    };
    if lib.contains('/') && !Path::new(lib).exists() {
        return Err(err("no such file".into()));
    }
    // SAFETY: loading ONNX Runtime runs its initialisers, which are sound to run once; the library
    // is leaked below so the API table's function pointers stay valid for the whole process.
    let library = unsafe { libloading::Library::new(lib) }.map_err(|e| err(e.to_string()))?;
    let library: &'static libloading::Library = Box::leak(Box::new(library));
    // SAFETY: `OrtGetApiBase` has this signature in every ONNX Runtime release (onnxruntime_c_api.h).
    let get_base: libloading::Symbol<unsafe extern "C" fn() -> *const ort_sys::OrtApiBase> =
        unsafe { library.get(b"OrtGetApiBase") }
            .map_err(|e| err(format!("not an ONNX Runtime library: {e}")))?;
    // SAFETY: the symbol is the C entry point; it returns a pointer to a static struct.
    let base = unsafe { get_base() };
    if base.is_null() {
        return Err(err("OrtGetApiBase returned null".into()));
    }
    // SAFETY: `base` is non-null and points to ONNX Runtime's static OrtApiBase.
    let (version, api) = unsafe {
        let v = ((*base).GetVersionString)();
        let version = if v.is_null() {
            "unknown".to_string()
        } else {
            std::ffi::CStr::from_ptr(v).to_string_lossy().into_owned()
        };
        (version, ((*base).GetApi)(ort_sys::ORT_API_VERSION))
    };
    if api.is_null() {
        return Err(err(format!(
            "version {version} does not provide API version {} (too old)",
            ort_sys::ORT_API_VERSION
        )));
    }
    // SAFETY: `api` points to a valid, static OrtApi table of the requested version.
    Ok((unsafe { (*api).clone() }, version))
}
