//! A damaged record length must not make the run reader allocate what the file does not have.
//! The `mcap` crate's sans-io reader zero-fills the whole of what it asks for before a read; a
//! cut or corrupt file whose length field claims 200 MiB made every open clear that much (found
//! by profiling the run_reader fuzz target: its time went to page faults and memset). A
//! counting allocator records the largest single allocation while the file is read.
#![allow(clippy::unwrap_used, clippy::expect_used)]
// A global allocator is an `unsafe impl`; it only forwards to the system allocator.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use adsim_io::run::RunReader;

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The opcode and length of each top-level record, up to `n` of them.
fn records(file: &[u8], n: usize) -> Vec<(u8, usize, u64)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while out.len() < n && pos + 9 <= file.len() {
        let len = u64::from_le_bytes(file[pos + 1..pos + 9].try_into().unwrap());
        out.push((file[pos], pos, len));
        pos += 9 + len as usize;
    }
    out
}

#[test]
fn a_record_length_claiming_200_mib_is_read_with_buffers_of_the_files_size() {
    let corpus = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/run_reader");
    let mut file = std::fs::read(corpus.join("run_whole_table_2s")).unwrap();
    let (_, at, _) = *records(&file, 16)
        .iter()
        .find(|(op, _, _)| *op == mcap::records::op::CHUNK)
        .expect("the run has a chunk");
    file[at + 1..at + 9].copy_from_slice(&(200u64 << 20).to_le_bytes());
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("reader_memory");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("damaged.mcap");
    std::fs::write(&path, &file).unwrap();

    LARGEST.store(0, Ordering::Relaxed);
    let mut reader = RunReader::open(&path).unwrap();
    let read = reader.by_ref().count();
    let largest = LARGEST.load(Ordering::Relaxed);
    let why = reader
        .truncated()
        .expect("the damaged file reads as truncated");
    assert!(
        largest < 4 << 20,
        "largest allocation {largest} B for a {} B file ({read} messages; {why})",
        file.len()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
