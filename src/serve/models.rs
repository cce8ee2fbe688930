//! The served models: each with its own engine, so batches form per model; one is the default.

use std::collections::BTreeMap;

use super::ServeError;
use super::engine::Engine;
use super::model_info::ModelInfo;

/// One served model: what clients are told about it and the engine that runs it.
pub struct ServedModel {
    pub info: ModelInfo,
    pub engine: Engine,
}

/// Every served model by name (name order), and which one answers requests that name none.
pub struct Models {
    models: BTreeMap<String, ServedModel>,
    default: String,
}

impl Models {
    /// Refuses an empty catalogue, a name served twice and a default that is not served.
    pub fn new(models: Vec<ServedModel>, default: &str) -> Result<Self, String> {
        let mut by_name = BTreeMap::new();
        for m in models {
            let name = m.info.name.clone();
            if by_name.insert(name.clone(), m).is_some() {
                return Err(format!(
                    "two models are named {name:?}; each served model needs its own name"
                ));
            }
        }
        if !by_name.contains_key(default) {
            let names: Vec<&str> = by_name.keys().map(String::as_str).collect();
            return Err(format!(
                "--default-model {default:?} is not among the served models ({})",
                names.join(", ")
            ));
        }
        Ok(Self {
            models: by_name,
            default: default.to_string(),
        })
    }

    /// The model a request names (`field` in messages); absent or empty = the default one.
    pub fn get(&self, name: Option<&str>, field: &str) -> Result<&ServedModel, ServeError> {
        let name = name.filter(|n| !n.is_empty()).unwrap_or(&self.default);
        self.models
            .get(name)
            .ok_or_else(|| ServeError::UnknownModel {
                field: field.to_string(),
                got: name.to_string(),
                available: self.names(),
            })
    }

    pub fn default_model(&self) -> &ServedModel {
        &self.models[&self.default]
    }

    pub fn default_name(&self) -> &str {
        &self.default
    }

    /// In name order.
    pub fn iter(&self) -> impl Iterator<Item = &ServedModel> {
        self.models.values()
    }

    pub fn names(&self) -> Vec<String> {
        self.models.keys().cloned().collect()
    }
}
