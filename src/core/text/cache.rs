//! Per-instruction cache of token features (instructions repeat; the encoder is frozen).

use std::collections::HashMap;

use super::{LanguageEncoder, TextError, TokenFeatures};

/// The cache is cleared when it reaches this many entries.
pub const CACHE_CAPACITY: usize = 4096;

/// Token features by instruction string, bounded by [`CACHE_CAPACITY`] (cleared when full).
#[derive(Debug, Default, Clone)]
pub struct FeatureCache {
    map: HashMap<String, TokenFeatures>,
}

impl FeatureCache {
    /// The features cached for `text`, if any.
    pub fn get(&self, text: &str) -> Option<&TokenFeatures> {
        self.map.get(text)
    }

    /// Stores the features of `text`, clearing the cache first if it is full.
    pub fn insert(&mut self, text: &str, features: TokenFeatures) {
        if self.map.len() >= CACHE_CAPACITY {
            self.map.clear();
        }
        self.map.insert(text.to_string(), features);
    }

    /// Number of cached instructions.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Drops every entry.
    pub fn clear(&mut self) {
        self.map.clear();
    }

    /// The features of `text`: cached, or computed by `compute` and cached. An empty
    /// instruction is refused before anything runs.
    pub fn get_or_encode(
        &mut self,
        text: &str,
        compute: impl FnOnce(&str) -> Result<TokenFeatures, TextError>,
    ) -> Result<TokenFeatures, TextError> {
        if text.trim().is_empty() {
            return Err(TextError::Empty);
        }
        if let Some(f) = self.get(text) {
            return Ok(f.clone());
        }
        let features = compute(text)?;
        self.insert(text, features.clone());
        Ok(features)
    }
}

/// A frozen text model: its tokenizer and its transformer, without a cache.
pub trait TextModel: Send {
    /// Token ids of `text` as the model sees them (special tokens included, truncated).
    fn tokenize(&self, text: &str) -> Result<Vec<u32>, TextError>;
    /// Last hidden states of `ids`: `ids.len()` rows of [`Self::hidden_size`], row-major.
    fn hidden_states(&mut self, ids: &[u32]) -> Result<Vec<f32>, TextError>;
    /// Token features of `ids` (no cache).
    fn forward_ids(&mut self, ids: &[u32]) -> Result<TokenFeatures, TextError> {
        let data = self.hidden_states(ids)?;
        Ok(TokenFeatures { n_tokens: ids.len(), dim: self.hidden_size(), data })
    }
    /// Width of each token feature.
    fn hidden_size(&self) -> usize;
    /// The model and where it was loaded from, for the logs.
    fn description(&self) -> String;
}

/// A [`TextModel`] with a per-instruction [`FeatureCache`]: the [`LanguageEncoder`] the policy
/// uses. The model's own methods are reachable through `Deref`.
pub struct Cached<M> {
    model: M,
    cache: FeatureCache,
}

impl<M> Cached<M> {
    pub fn new(model: M) -> Self {
        Self { model, cache: FeatureCache::default() }
    }

    /// Number of cached instructions.
    pub fn cached(&self) -> usize {
        self.cache.len()
    }

    /// Drops every cached instruction.
    pub fn clear_cache(&mut self) {
        self.cache.clear();
    }

    /// The model, for changes that invalidate the cached features (the cache is cleared).
    pub fn model_mut_clearing_cache(&mut self) -> &mut M {
        self.cache.clear();
        &mut self.model
    }
}

impl<M: TextModel> Cached<M> {
    /// Token ids of `text` as the model sees them.
    pub fn tokenize(&self, text: &str) -> Result<Vec<u32>, TextError> {
        self.model.tokenize(text)
    }

    /// Token features of `ids`, computed (not cached).
    pub fn forward_ids(&mut self, ids: &[u32]) -> Result<TokenFeatures, TextError> {
        self.model.forward_ids(ids)
    }
}

impl<M> std::ops::Deref for Cached<M> {
    type Target = M;
    fn deref(&self) -> &M {
        &self.model
    }
}

impl<M: std::fmt::Debug> std::fmt::Debug for Cached<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cached")
            .field("model", &self.model)
            .field("cached", &self.cache.len())
            .finish()
    }
}

impl<M: TextModel> LanguageEncoder for Cached<M> {
    fn dim(&self) -> usize {
        self.model.hidden_size()
    }

    fn encode(&mut self, text: &str) -> Result<TokenFeatures, TextError> {
        let model = &mut self.model;
        self.cache.get_or_encode(text, |t| {
            let ids = model.tokenize(t)?;
            model.forward_ids(&ids)
        })
    }

    fn describe(&self) -> String {
        self.model.description()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounded_and_keyed_by_text() {
        let mut c = FeatureCache::default();
        let f = |v: f32| TokenFeatures { n_tokens: 1, dim: 1, data: vec![v] };
        c.insert("a", f(1.0));
        c.insert("b", f(2.0));
        assert_eq!(c.get("a"), Some(&f(1.0)));
        assert_eq!(c.get("b"), Some(&f(2.0)));
        assert_eq!(c.get("c"), None);
        for i in 0..CACHE_CAPACITY {
            c.insert(&i.to_string(), f(0.0));
        }
        assert!(c.len() <= CACHE_CAPACITY);
        assert_eq!(c.get("a"), None, "cleared when full");
    }

    #[test]
    fn get_or_encode_computes_once_and_refuses_blank_text() {
        let mut c = FeatureCache::default();
        let mut calls = 0;
        let f = TokenFeatures { n_tokens: 1, dim: 1, data: vec![3.0] };
        for _ in 0..3 {
            let got = c
                .get_or_encode("push the button", |_| {
                    calls += 1;
                    Ok(f.clone())
                })
                .unwrap();
            assert_eq!(got, f);
        }
        assert_eq!(calls, 1);
        assert!(matches!(c.get_or_encode("  ", |_| unreachable!()), Err(TextError::Empty)));
        assert!(c.get_or_encode("x", |_| Err(TextError::Empty)).is_err());
        assert_eq!(c.get("x"), None, "a failed encode is not cached");
    }
}
