//! The monitor's bounded histories: the newest items, up to a capacity, the oldest
//! dropped as new ones come, so a session of any length holds the page's memory fixed.

use std::collections::VecDeque;
use std::ops::Deref;

/// The newest `capacity` items pushed, oldest first.
pub(super) struct Recent<T> {
    items: VecDeque<T>,
    capacity: usize,
}

impl<T> Recent<T> {
    pub(super) fn new(capacity: usize) -> Self {
        Recent {
            items: VecDeque::new(),
            capacity,
        }
    }

    /// Adds `item`, dropping the oldest past the capacity.
    pub(super) fn push(&mut self, item: T) {
        self.items.push_back(item);
        while self.items.len() > self.capacity {
            self.items.pop_front();
        }
    }
}

impl<T> Deref for Recent<T> {
    type Target = VecDeque<T>;

    fn deref(&self) -> &VecDeque<T> {
        &self.items
    }
}

impl<T: serde::Serialize> serde::Serialize for Recent<T> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.items.serialize(serializer)
    }
}

#[cfg(test)]
mod tests {
    use super::Recent;

    #[test]
    fn the_oldest_items_go_past_the_capacity() {
        let mut recent = Recent::new(3);
        for i in 0..5 {
            recent.push(i);
        }
        assert_eq!(recent.iter().copied().collect::<Vec<_>>(), [2, 3, 4]);
        assert_eq!(serde_json::to_string(&recent).unwrap(), "[2,3,4]");
    }
}
