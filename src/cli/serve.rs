use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use clap::Args;

use usip::detect::{Detector, Int8Calibration, Precision, UsipDetector};
use usip::inference::Matmul;
use usip::model::{FpnConfig, MANIFEST_FILE, WEIGHTS_FILE, default_model_dir};
use usip::serve::{LogFormat, ModelInfo, ServeConfig, Server};

/// Serve the detector over gRPC and HTTP until SIGTERM or SIGINT, then drain and exit 0.
#[derive(Debug, Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub config: ServeConfig,
    /// Serve a randomly initialised network of this built-in configuration (paper, small, tiny)
    /// instead of a model directory: for benchmarks and smoke tests only.
    #[arg(long, conflicts_with_all = ["model", "models"])]
    pub random_config: Option<String>,
}

/// Loads the model directory (default: the shipped model), or builds a random network of
/// `random_config` with a fixed seed, at `precision`, and describes it for clients.
pub fn load_model(
    model: Option<&Path>,
    random_config: Option<&str>,
    matmul: Matmul,
    precision: Precision,
) -> anyhow::Result<(Arc<dyn Detector>, ModelInfo)> {
    let mut memory_bytes = 0;
    let mut calibration = None;
    let mut detector = match random_config {
        Some(name) => UsipDetector::random_with(
            FpnConfig::by_name(name).with_context(|| format!("unknown config {name}"))?,
            1,
            matmul,
        ),
        None => {
            let dir = model.map_or_else(default_model_dir, Path::to_path_buf);
            memory_bytes = std::fs::metadata(dir.join(WEIGHTS_FILE)).map_or(0, |m| m.len());
            if precision == Precision::Int8 {
                calibration = Int8Calibration::read(&dir)?;
            }
            UsipDetector::load_with(&dir, matmul)
                .with_context(|| format!("loading model {}", dir.display()))?
        }
    };
    let share = detector
        .set_precision(precision, calibration.as_ref())
        .map_err(anyhow::Error::msg)?;
    tracing::info!(
        ?matmul,
        ?precision,
        tiled_layers = detector.tiled_layers(),
        int16_layers = detector.int16_layers(),
        int8_layers = detector.int8_layers(),
        calibration_shift = ?detector.tile_shift(),
        calibration_share_within_2cm = ?share,
        "matrix-product kernel"
    );
    let m = detector.manifest();
    let info = ModelInfo {
        name: m.name.clone(),
        version: m.version.clone(),
        config: serde_json::to_value(&m.config).context("model config as JSON")?,
        sha256: m.weights_sha256.clone(),
        min_points: detector.min_points(),
        max_keypoints: detector.max_keypoints(),
        memory_bytes,
        descriptors: ModelInfo::descriptors_of(&detector),
    };
    Ok((Arc::new(detector), info))
}

/// The model folders of `--models`: its subfolders holding a manifest, in name order.
fn model_folders(dir: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("reading --models {}", dir.display()))?;
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry?;
        // an alias such as models/default -> kitti-hdl64 would serve one model twice
        if entry.file_type()?.is_symlink() {
            continue;
        }
        let path = entry.path();
        if path.join(MANIFEST_FILE).is_file() {
            let name = path
                .file_name()
                .and_then(|n| n.to_str())
                .with_context(|| format!("--models: {} is no UTF-8 name", path.display()))?;
            found.push((name.to_string(), path.clone()));
        }
    }
    found.sort();
    anyhow::ensure!(
        !found.is_empty(),
        "--models {}: no subfolder holds a {MANIFEST_FILE}",
        dir.display()
    );
    Ok(found)
}

fn init_logs(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colour codes only on a terminal: in files and pipes they are noise.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stdout());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi);
    match format {
        LogFormat::Json => builder.json().with_current_span(true).init(),
        LogFormat::Text => builder.init(),
    }
}

impl ServeArgs {
    pub fn run(self) -> anyhow::Result<()> {
        init_logs(self.config.log_format);
        // ApiKey's Debug is redacted, so the whole configuration can be logged.
        tracing::info!(config = ?self.config, "starting");
        let config = &self.config;
        let mut models = Vec::new();
        // `--model` (or the shipped model) unless `--models` alone names what to serve
        if config.models.is_none() || config.model.is_some() || self.random_config.is_some() {
            models.push(load_model(
                config.model.as_deref(),
                self.random_config.as_deref(),
                config.matmul,
                config.precision,
            )?);
        }
        let default = config
            .default_model
            .clone()
            .or_else(|| models.first().map(|(_, info)| info.name.clone()));
        if let Some(dir) = &config.models {
            for (name, path) in model_folders(dir)? {
                let (detector, mut info) =
                    load_model(Some(&path), None, config.matmul, config.precision)?;
                // named by its folder: two copies of one model differ only there
                info.name = name;
                models.push((detector, info));
            }
        }
        for (_, info) in &models {
            tracing::info!(name = %info.name, version = %info.version, sha256 = %info.sha256, memory_bytes = info.memory_bytes, "model loaded");
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .thread_name("usip-io")
            .build()?;
        runtime.block_on(async {
            let server = Server::start_models(&self.config, models, default.as_deref()).await?;
            let report = server.run_until_signal().await?;
            if report.left_over > 0 {
                tracing::warn!(
                    left_over = report.left_over,
                    "drain timeout cut in-flight work short"
                );
            }
            anyhow::Ok(())
        })
    }
}
