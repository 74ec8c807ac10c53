//! The list a message carries ([`PooledVec`]), whose buffer goes back to its
//! thread's pool when the message is dropped and comes out of it for the next,
//! so that a thread running a whole fleet allocates nothing per tick.

use std::cell::{Cell, RefCell};
use std::ops::{Deref, DerefMut};
use std::thread::LocalKey;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The most a thread's pool of one element type keeps, in bytes of capacity:
/// room for every buffer in flight at once in a tick of wedge-1000 (half of
/// this is not, since a follower's estimate carries a rejoin's reference:
/// sim's test `a_run_for_its_metrics_allocates_nothing_per_tick`), and a
/// bound on what a thread that only drops can hold.
pub const POOL_BYTES: usize = 2 << 20;

thread_local! {
    static REUSE: Cell<bool> = const { Cell::new(false) };
}

/// From now on, buffers dropped on this thread are kept for the next lists
/// made on it (see the module's doc).
pub fn reuse_buffers_on_this_thread() {
    REUSE.with(|r| r.set(true));
}

/// An element type with a pool of buffers per thread.
pub trait Pooled: Sized + 'static {
    /// This thread's pool: spare buffers, empty, and their capacity in bytes.
    fn pool() -> &'static LocalKey<RefCell<Pool<Self>>>;
}

/// Spare buffers of one element type on one thread.
pub struct Pool<T> {
    spare: Vec<Vec<T>>,
    bytes: usize,
}

impl<T> Pool<T> {
    /// An empty pool.
    pub const fn new() -> Pool<T> {
        Pool {
            spare: Vec::new(),
            bytes: 0,
        }
    }
}

impl<T> Default for Pool<T> {
    fn default() -> Pool<T> {
        Pool::new()
    }
}

/// Gives `T` its own pool per thread.
macro_rules! pooled {
    ($($t:ty),* $(,)?) => {$(
        impl $crate::pool::Pooled for $t {
            fn pool() -> &'static ::std::thread::LocalKey<
                ::std::cell::RefCell<$crate::pool::Pool<$t>>,
            > {
                ::std::thread_local! {
                    static POOL: ::std::cell::RefCell<$crate::pool::Pool<$t>> =
                        const { ::std::cell::RefCell::new($crate::pool::Pool::new()) };
                }
                &POOL
            }
        }
    )*};
}
pub(crate) use pooled;

/// A `Vec<T>` whose buffer comes from and goes back to this thread's pool.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(
    transparent,
    bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>")
)]
/// A tick's messages are made by one node and dropped by another (the sim's
/// camera frames by the robots, their views by the leader): with plain `Vec`s
/// every tick would allocate a buffer per frame, view, estimate and truth and
/// free it a moment later. A thread that runs a whole fleet in process (the
/// offline simulator) calls [`reuse_buffers_on_this_thread`], and from then on
/// reuses the same few buffers every tick: a run allocates nothing per tick
/// once the pool holds a buffer per message in flight. The pool keeps at most
/// [`POOL_BYTES`] of buffers per element type and thread (2 MiB). Other threads
/// free a dropped buffer as a `Vec` would: an agent drops what another thread
/// decoded, and would only fill its pool.
///
/// On the wire a [`PooledVec`] is its `Vec`: the same bytes in every format,
/// the same schema.
#[schemars(transparent)]
pub struct PooledVec<T: Pooled>(Vec<T>);

impl<T: Pooled> PooledVec<T> {
    /// An empty list, on a spare buffer if this thread has one.
    pub fn new() -> PooledVec<T> {
        let spare = T::pool()
            .try_with(|pool| {
                let mut pool = pool.borrow_mut();
                let buf = pool.spare.pop()?;
                pool.bytes -= bytes_of(&buf);
                Some(buf)
            })
            .ok()
            .flatten();
        PooledVec(spare.unwrap_or_default())
    }

    /// An empty list with room for `n` elements.
    pub fn with_capacity(n: usize) -> PooledVec<T> {
        let mut list = PooledVec::new();
        list.0.reserve(n);
        list
    }
}

fn bytes_of<T>(buf: &Vec<T>) -> usize {
    buf.capacity() * std::mem::size_of::<T>()
}

impl<T: Pooled> Drop for PooledVec<T> {
    fn drop(&mut self) {
        let mut buf = std::mem::take(&mut self.0);
        if buf.capacity() == 0 || !REUSE.try_with(Cell::get).unwrap_or(false) {
            return;
        }
        buf.clear();
        // A thread that is ending has no pool left: the buffer is just freed.
        let _ = T::pool().try_with(|pool| {
            let mut pool = pool.borrow_mut();
            let bytes = bytes_of(&buf);
            if pool.bytes + bytes <= POOL_BYTES {
                pool.bytes += bytes;
                pool.spare.push(buf);
            }
        });
    }
}

impl<T: Pooled> Default for PooledVec<T> {
    fn default() -> PooledVec<T> {
        PooledVec::new()
    }
}

impl<T: Pooled> Deref for PooledVec<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.0
    }
}

impl<T: Pooled> DerefMut for PooledVec<T> {
    fn deref_mut(&mut self) -> &mut Vec<T> {
        &mut self.0
    }
}

impl<T: Pooled + Clone> Clone for PooledVec<T> {
    fn clone(&self) -> PooledVec<T> {
        let mut list = PooledVec::with_capacity(self.len());
        list.extend_from_slice(self);
        list
    }
}

impl<T: Pooled + std::fmt::Debug> std::fmt::Debug for PooledVec<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl<T: Pooled + PartialEq> PartialEq for PooledVec<T> {
    fn eq(&self, other: &PooledVec<T>) -> bool {
        self.0 == other.0
    }
}

impl<T: Pooled> From<Vec<T>> for PooledVec<T> {
    fn from(v: Vec<T>) -> PooledVec<T> {
        PooledVec(v)
    }
}

impl<T: Pooled> FromIterator<T> for PooledVec<T> {
    fn from_iter<I: IntoIterator<Item = T>>(iter: I) -> PooledVec<T> {
        let mut list = PooledVec::new();
        list.extend(iter);
        list
    }
}

impl<'a, T: Pooled> IntoIterator for &'a PooledVec<T> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl<'a, T: Pooled> IntoIterator for &'a mut PooledVec<T> {
    type Item = &'a mut T;
    type IntoIter = std::slice::IterMut<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
    struct Probe(u64);
    pooled!(Probe);

    fn spare() -> (usize, usize) {
        Probe::pool().with(|p| {
            let p = p.borrow();
            (p.spare.len(), p.bytes)
        })
    }

    #[test]
    fn a_thread_keeps_no_buffer_unless_it_reuses() {
        drop(PooledVec::from(vec![Probe(1)]));
        assert_eq!(spare(), (0, 0));
    }

    #[test]
    fn a_dropped_buffer_is_the_next_lists_buffer() {
        reuse_buffers_on_this_thread();
        let mut a: PooledVec<Probe> = (0..10).map(Probe).collect();
        a.push(Probe(10));
        let (ptr, cap) = (a.as_ptr(), a.capacity());
        drop(a);
        assert_eq!(spare(), (1, cap * 8));
        let b = PooledVec::<Probe>::new();
        assert!(b.is_empty(), "a reused buffer comes back empty");
        assert_eq!((b.as_ptr(), b.capacity()), (ptr, cap));
        assert_eq!(spare(), (0, 0));
    }

    #[test]
    fn the_pool_keeps_no_more_than_its_bytes() {
        reuse_buffers_on_this_thread();
        let per = POOL_BYTES / 8 / 4;
        let lists: Vec<PooledVec<Probe>> = (0..6)
            .map(|_| PooledVec::from(Vec::with_capacity(per)))
            .collect();
        drop(lists);
        assert_eq!(spare(), (4, POOL_BYTES));
    }

    #[test]
    fn on_the_wire_it_is_its_vec() {
        let v = vec![Probe(1), Probe(2)];
        let list = PooledVec::from(v.clone());
        assert_eq!(
            serde_json::to_string(&list).unwrap(),
            serde_json::to_string(&v).unwrap()
        );
        let cfg = bincode::config::standard();
        assert_eq!(
            bincode::serde::encode_to_vec(&list, cfg).unwrap(),
            bincode::serde::encode_to_vec(&v, cfg).unwrap()
        );
        let back: PooledVec<Probe> = serde_json::from_str("[1,2]").unwrap();
        assert_eq!(back, list);
    }
}
