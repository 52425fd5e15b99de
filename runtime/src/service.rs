//! Kestrel's iceoryx2 service type: `ipc::Service` in every respect but two — the reference
//! counting of each loaned sample's shared state comes from a recycling pool instead of a fresh
//! `Rc` per loan, and its dynamic storages are owner-only ([`OwnerOnly`]).
//!
//! iceoryx2 0.10's `Publisher::loan_uninit` wraps every chunk's shared state in the service's
//! `ArcThreadSafetyPolicy`; for `ipc::Service` that is an `Rc`, one heap allocation per
//! publish, on every tick of every role. [`PooledRc`] is the same single-threaded reference
//! count, but its blocks return to a per-thread free list when the last reference drops and are
//! reused by the next loan: after the first few ticks the real-time path allocates nothing
//! (tests/tests/role_allocation.rs). Every process of a run uses this one type, so they agree on
//! everything the service type decides.
//!
//! iceoryx2 creates every shared-memory file 0600 but one: the per-prefix management segment
//! (`..._node.0_10_0.global_mgmt`, the node counter), which it makes 0666 so that any user may
//! share a prefix. Its name is predictable from the run id, and 16 bytes written into it stop
//! every later node of the run. [`OwnerOnly`] wraps iceoryx2's POSIX shared-memory storage:
//! global access is never granted, and a storage is opened only if its file is the caller's
//! own and private, so that a file another user made in `/dev/shm` under a run's name is
//! refused rather than trusted.

use core::fmt::Debug;
use core::marker::PhantomData;
use core::mem::MaybeUninit;
use core::ops::Deref;
use core::ptr::NonNull;
use core::time::Duration;
use std::alloc::Layout;
use std::cell::Cell;

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_memory::bump_allocator::BumpAllocator as InitAllocator;
use iceoryx2_bb_posix::file::AccessMode;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use iceoryx2_cal::dynamic_storage::{
    DynamicStorage, DynamicStorageBuilder, DynamicStorageCreateError, DynamicStorageOpenError, DynamicStorageOpenOrCreateError,
};
use iceoryx2_cal::named_concept::{
    FileName, NamedConcept, NamedConceptBuilder, NamedConceptConfiguration, NamedConceptDoesExistError, NamedConceptListError,
    NamedConceptMgmt, NamedConceptPathHintRemoveError, NamedConceptRemoveError, Path,
};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// `ipc::Service` with pooled per-sample reference counts.
#[derive(Debug, Clone)]
pub struct KestrelService {}

impl iceoryx2::service::Service for KestrelService {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = OwnerOnly<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = OwnerOnly<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = PooledRc<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> = dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<KestrelService> for KestrelService {}

// -------------------------------------------------------------------------------------------
// Owner-only dynamic storage
// -------------------------------------------------------------------------------------------

type PosixStorage<T> = dynamic_storage::posix_shared_memory::Storage<T>;
type PosixBuilder<'builder, T> = dynamic_storage::posix_shared_memory::Builder<'builder, T>;
type PosixConfiguration<T> = dynamic_storage::posix_shared_memory::Configuration<T>;

/// iceoryx2's POSIX shared-memory dynamic storage, owner-only: created 0600 (never with the
/// global access iceoryx2 asks for its management segment), and opened only if the file in
/// `/dev/shm` belongs to this process's effective user and no one else may read or write it.
#[derive(Debug)]
pub struct OwnerOnly<T: Debug + Send + Sync + ZeroCopySend>(PosixStorage<T>);

/// The builder of [`OwnerOnly`].
#[derive(Debug)]
pub struct OwnerOnlyBuilder<'builder, T: Debug + Send + Sync + ZeroCopySend> {
    inner: PosixBuilder<'builder, T>,
    name: FileName,
    config: PosixConfiguration<T>,
}

/// Why a shared-memory file may not be trusted; None if it is a regular file of this
/// process's effective user that no one else may read or write.
pub fn untrusted_shm_file(path: &std::path::Path) -> Option<String> {
    match std::fs::symlink_metadata(path) {
        Ok(metadata) => untrusted_metadata(path, &metadata),
        Err(error) => Some(format!("{}: {error}", path.display())),
    }
}

/// [`untrusted_shm_file`] of a file whose metadata is at hand (of a descriptor already open,
/// so that what is judged is what was opened).
pub fn untrusted_metadata(path: &std::path::Path, metadata: &std::fs::Metadata) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    if !metadata.file_type().is_file() {
        Some(format!("{} is not a regular file", path.display()))
    } else if metadata.uid() != euid {
        Some(format!("{} belongs to uid {}, not to uid {euid}", path.display(), metadata.uid()))
    } else if metadata.mode() & 0o077 != 0 {
        Some(format!("{} has mode {:04o}: others may read or write it", path.display(), metadata.mode() & 0o7777))
    } else {
        None
    }
}

/// `storage`, opened under `name` with `config`, if its file is trusted ([`untrusted_shm_file`]).
fn trusted<T: Debug + Send + Sync + ZeroCopySend>(
    storage: PosixStorage<T>,
    name: &FileName,
    config: &PosixConfiguration<T>,
) -> Result<OwnerOnly<T>, DynamicStorageOpenError> {
    let file = config.path_for(name).file_name();
    let path = std::path::Path::new("/dev/shm").join(file.to_string());
    match untrusted_shm_file(&path) {
        None => Ok(OwnerOnly(storage)),
        Some(why) => {
            // iceoryx2 passes on only an error kind: the reason goes to stderr.
            // A stderr whose reader has gone loses the line, not the refusal.
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "kestrel: refusing shared memory that is not private: {why}");
            Err(DynamicStorageOpenError::InternalError)
        }
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend> NamedConceptBuilder<OwnerOnly<T>> for OwnerOnlyBuilder<'_, T> {
    fn new(name: &FileName) -> Self {
        Self { inner: PosixBuilder::new(name), name: *name, config: PosixConfiguration::default() }
    }

    fn config(self, config: &PosixConfiguration<T>) -> Self {
        Self { inner: self.inner.config(config), name: self.name, config: config.clone() }
    }
}

impl<'builder, T: Debug + Send + Sync + ZeroCopySend> DynamicStorageBuilder<'builder, T, OwnerOnly<T>> for OwnerOnlyBuilder<'builder, T> {
    fn has_ownership(self, value: bool) -> Self {
        Self { inner: self.inner.has_ownership(value), ..self }
    }

    fn enable_global_access(self, _value: bool) -> Self {
        // Never: a run's files are its owner's alone.
        Self { inner: self.inner.enable_global_access(false), ..self }
    }

    fn supplementary_size(self, value: usize) -> Self {
        Self { inner: self.inner.supplementary_size(value), ..self }
    }

    fn timeout(self, value: Duration) -> Self {
        Self { inner: self.inner.timeout(value), ..self }
    }

    fn initializer<F: FnMut(&mut MaybeUninit<T>, &mut InitAllocator) -> bool + 'builder>(self, value: F) -> Self {
        Self { inner: self.inner.initializer(value), ..self }
    }

    fn create(self) -> Result<OwnerOnly<T>, DynamicStorageCreateError> {
        self.inner.create().map(OwnerOnly)
    }

    fn open(self, access_mode: AccessMode) -> Result<OwnerOnly<T>, DynamicStorageOpenError> {
        let storage = self.inner.open(access_mode)?;
        trusted(storage, &self.name, &self.config)
    }

    fn open_or_create(self) -> Result<OwnerOnly<T>, DynamicStorageOpenOrCreateError> {
        let storage = self.inner.open_or_create()?;
        Ok(trusted(storage, &self.name, &self.config)?)
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend> NamedConcept for OwnerOnly<T> {
    fn name(&self) -> &FileName {
        self.0.name()
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend> NamedConceptMgmt for OwnerOnly<T> {
    type Configuration = PosixConfiguration<T>;

    unsafe fn remove_cfg(name: &FileName, cfg: &Self::Configuration) -> Result<bool, NamedConceptRemoveError> {
        // SAFETY: the caller's contract is the wrapped storage's.
        unsafe { PosixStorage::<T>::remove_cfg(name, cfg) }
    }

    fn does_exist_cfg(name: &FileName, cfg: &Self::Configuration) -> Result<bool, NamedConceptDoesExistError> {
        PosixStorage::<T>::does_exist_cfg(name, cfg)
    }

    fn list_cfg(cfg: &Self::Configuration) -> Result<Vec<FileName>, NamedConceptListError> {
        PosixStorage::<T>::list_cfg(cfg)
    }

    fn default_prefix() -> FileName {
        PosixStorage::<T>::default_prefix()
    }

    fn default_path_hint() -> Path {
        PosixStorage::<T>::default_path_hint()
    }

    fn remove_path_hint(value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        PosixStorage::<T>::remove_path_hint(value)
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend> Abandonable for OwnerOnly<T> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: `this` points to a valid OwnerOnly, whose only field is the wrapped storage.
        unsafe { PosixStorage::<T>::abandon_in_place(NonNull::from(&mut this.as_mut().0)) };
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend> DynamicStorage<T> for OwnerOnly<T> {
    type Builder<'builder> = OwnerOnlyBuilder<'builder, T>;

    fn does_support_persistency() -> bool {
        PosixStorage::<T>::does_support_persistency()
    }

    fn has_ownership(&self) -> bool {
        self.0.has_ownership()
    }

    fn release_ownership(&self) {
        self.0.release_ownership()
    }

    fn acquire_ownership(&self) {
        self.0.acquire_ownership()
    }

    fn get(&self) -> &T {
        self.0.get()
    }

    fn default_suffix() -> FileName {
        PosixStorage::<T>::default_suffix()
    }

    unsafe fn __internal_set_type_name_in_config(config: &mut Self::Configuration, type_name: &str) {
        // SAFETY: the caller's contract is the wrapped storage's.
        unsafe { PosixStorage::<T>::__internal_set_type_name_in_config(config, type_name) }
    }
}

/// Size classes of the pool: 16-byte steps up to 1 KiB. Larger blocks bypass the pool.
const CLASS: usize = 16;
const CLASSES: usize = 64;

thread_local! {
    /// Heads of the intrusive free lists: a free block's first word points to the next one.
    static FREE: [Cell<*mut u8>; CLASSES] = const { [const { Cell::new(core::ptr::null_mut()) }; CLASSES] };
}

fn class_of(layout: Layout) -> Option<usize> {
    let class = layout.size().div_ceil(CLASS).max(1) - 1;
    (class < CLASSES && layout.align() <= CLASS).then_some(class)
}

/// The pool's layout for a class: every block of a class has the same size and alignment.
fn class_layout(class: usize) -> Layout {
    Layout::from_size_align((class + 1) * CLASS, CLASS).expect("a valid class layout")
}

fn take(layout: Layout) -> NonNull<u8> {
    let block = match class_of(layout) {
        Some(class) => FREE.with(|free| {
            let head = free[class].get();
            if head.is_null() {
                // SAFETY: the class layout has a non-zero size.
                unsafe { std::alloc::alloc(class_layout(class)) }
            } else {
                // SAFETY: a free block's first word holds the next free block (see `give`).
                free[class].set(unsafe { head.cast::<*mut u8>().read() });
                head
            }
        }),
        // SAFETY: callers pass the layout of a non-zero-sized `Shared<T>`.
        None => unsafe { std::alloc::alloc(layout) },
    };
    NonNull::new(block).unwrap_or_else(|| std::alloc::handle_alloc_error(layout))
}

/// Return a block taken with `layout` to this thread's free list.
///
/// # Safety
/// `block` came from [`take`] with the same `layout` and is no longer used.
unsafe fn give(block: NonNull<u8>, layout: Layout) {
    match class_of(layout) {
        Some(class) => FREE.with(|free| {
            // SAFETY: every class holds at least one pointer-sized, 16-aligned word.
            unsafe { block.as_ptr().cast::<*mut u8>().write(free[class].get()) };
            free[class].set(block.as_ptr());
        }),
        // SAFETY: taken with `alloc(layout)` above.
        None => unsafe { std::alloc::dealloc(block.as_ptr(), layout) },
    }
}

struct Shared<T> {
    count: Cell<usize>,
    value: T,
}

/// A single-threaded reference count whose blocks are recycled (see the module docs). Like
/// `Rc`, it is neither `Send` nor `Sync`: `KestrelService` ports stay on the thread that made
/// them, as `ipc::Service` ports do.
pub struct PooledRc<T> {
    shared: NonNull<Shared<T>>,
    _owns: PhantomData<Shared<T>>,
}

impl<T> PooledRc<T> {
    fn shared(&self) -> &Shared<T> {
        // SAFETY: the block lives while any PooledRc points to it.
        unsafe { self.shared.as_ref() }
    }
}

impl<T: Debug> Debug for PooledRc<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PooledRc").field("value", &self.shared().value).finish()
    }
}

impl<T> Clone for PooledRc<T> {
    fn clone(&self) -> Self {
        let count = &self.shared().count;
        count.set(count.get() + 1);
        Self { shared: self.shared, _owns: PhantomData }
    }
}

impl<T> Drop for PooledRc<T> {
    fn drop(&mut self) {
        let count = self.shared().count.get() - 1;
        self.shared().count.set(count);
        if count == 0 {
            // SAFETY: the last reference: drop the value, then recycle the block.
            unsafe {
                core::ptr::drop_in_place(&mut (*self.shared.as_ptr()).value);
                give(self.shared.cast(), Layout::new::<Shared<T>>());
            }
        }
    }
}

impl<T: Send + Debug + Abandonable> Abandonable for PooledRc<T> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // As `SingleThreaded` does: the sole owner abandons the value in place (its block is
        // then never recycled); a shared one only gives up its reference.
        let this = unsafe { this.as_mut() };
        if this.shared().count.get() == 1 {
            unsafe { T::abandon_in_place(NonNull::from(&mut (*this.shared.as_ptr()).value)) };
        } else {
            unsafe { core::ptr::drop_in_place(this) };
        }
    }
}

/// Access to the value behind a [`PooledRc`], holding a reference like `SingleThreaded`'s guard.
pub struct PooledGuard<'parent, T> {
    data: PooledRc<T>,
    _lifetime: PhantomData<&'parent ()>,
}

impl<T> Deref for PooledGuard<'_, T> {
    type Target = T;

    fn deref(&self) -> &T {
        &self.data.shared().value
    }
}

impl<'parent, T: Send + Debug + Abandonable> LockGuard<'parent, T> for PooledGuard<'parent, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PooledRc<T> {
    type LockGuard<'parent>
        = PooledGuard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        let block = take(Layout::new::<Shared<T>>()).cast::<Shared<T>>();
        // SAFETY: a fresh block of the right layout.
        unsafe { block.as_ptr().write(Shared { count: Cell::new(1), value }) };
        Ok(Self { shared: block, _owns: PhantomData })
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        PooledGuard { data: self.clone(), _lifetime: PhantomData }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::sync::Arc;

    #[derive(Debug)]
    struct Counted(Arc<AtomicU32>);

    impl Drop for Counted {
        fn drop(&mut self) {
            self.0.fetch_add(1, Ordering::SeqCst);
        }
    }

    impl Abandonable for Counted {
        unsafe fn abandon_in_place(_: NonNull<Self>) {}
    }

    #[test]
    fn the_value_drops_once_with_its_last_reference_and_its_block_is_reused() {
        let drops = Arc::new(AtomicU32::new(0));
        let first = PooledRc::new(Counted(drops.clone())).unwrap();
        let address = first.shared.as_ptr() as usize;
        let second = first.clone();
        {
            let guard = first.lock();
            assert_eq!(guard.0.load(Ordering::SeqCst), 0);
        }
        drop(first);
        assert_eq!(drops.load(Ordering::SeqCst), 0, "still referenced");
        assert_eq!(second.shared().count.get(), 1);
        drop(second);
        assert_eq!(drops.load(Ordering::SeqCst), 1, "dropped exactly once");
        let again = PooledRc::new(Counted(drops.clone())).unwrap();
        assert_eq!(again.shared.as_ptr() as usize, address, "the block came back from the pool");
    }
}
