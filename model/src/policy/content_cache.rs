//! A map from content keys to values computed once, shared by training worker threads: what
//! the feature and stem caches have in common.

use std::collections::HashMap;
use std::hash::Hash;
use std::sync::{Mutex, MutexGuard, PoisonError};

/// Values by key, each computed on first sight only.
#[derive(Debug)]
pub(super) struct ContentCache<K, V> {
    map: Mutex<HashMap<K, V>>,
}

impl<K, V> Default for ContentCache<K, V> {
    fn default() -> Self {
        Self {
            map: Mutex::new(HashMap::new()),
        }
    }
}

impl<K: Hash + Eq, V: Clone> ContentCache<K, V> {
    /// The value of `key`, computed by `compute` when not held yet. The lock is not held while
    /// computing, so two threads may compute the same value; the first insert wins.
    pub(super) fn get_or_compute<E>(
        &self,
        key: K,
        compute: impl FnOnce() -> Result<V, E>,
    ) -> Result<V, E> {
        if let Some(hit) = self.lock().get(&key) {
            return Ok(hit.clone());
        }
        let value = compute()?;
        Ok(self.lock().entry(key).or_insert(value).clone())
    }

    /// Values held.
    pub(super) fn len(&self) -> usize {
        self.lock().len()
    }

    fn lock(&self) -> MutexGuard<'_, HashMap<K, V>> {
        // A panic while holding the lock leaves the map as it was: use it.
        self.map.lock().unwrap_or_else(PoisonError::into_inner)
    }
}
