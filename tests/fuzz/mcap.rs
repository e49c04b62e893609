//! MCAP seeds for the fuzzer: the record layout of a file (every record boundary, inside
//! uncompressed chunks too, and every numeric field of the record headers), and a rewriter that
//! re-encodes a log's records (uncompressed, with or without CRCs, or with one message's payload
//! mutated and every length and CRC correct, so the mutation reaches the message decoders).

use std::collections::BTreeMap;
use std::io::Cursor;
use std::ops::Range;

use mcap::records::{op, MessageHeader, Metadata, Record};

use super::{Num, Seed};

/// Field layouts of the record bodies the walker knows: `S` string (u32 length + bytes), `M` map
/// (u32 byte length + entries), `B` u32-length bytes, `b` u64-length bytes; the rest is data.
#[derive(Clone, Copy)]
enum F {
    U8,
    U16,
    U32,
    U64,
    S,
    M,
    B,
}

fn layout(opcode: u8) -> &'static [F] {
    use F::*;
    match opcode {
        op::HEADER => &[S, S],
        op::FOOTER => &[U64, U64, U32],
        op::SCHEMA => &[U16, S, S, B],
        op::CHANNEL => &[U16, U16, S, S, M],
        op::MESSAGE => &[U16, U32, U64, U64],
        op::MESSAGE_INDEX => &[U16, U32],
        op::CHUNK_INDEX => &[U64, U64, U64, U64, M, U64, S, U64, U64],
        op::STATISTICS => &[U64, U16, U32, U32, U32, U32, U64, U64, M],
        op::METADATA => &[S, M],
        op::METADATA_INDEX => &[U64, U64, S],
        op::SUMMARY_OFFSET => &[U8, U64, U64],
        op::DATA_END => &[U32],
        _ => &[],
    }
}

fn u32_at(b: &[u8], at: usize) -> Option<usize> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?) as usize)
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// Walk the records in `range` of `b`, adding boundaries and numeric fields.
fn walk(
    b: &[u8],
    range: Range<usize>,
    bounds: &mut Vec<usize>,
    fields: &mut Vec<(Range<usize>, Num)>,
) {
    let mut at = range.start;
    while at + 9 <= range.end {
        bounds.push(at);
        let opcode = b[at];
        let Some(len) = u64_at(b, at + 1) else { return };
        fields.push((at..at + 1, Num::U8));
        fields.push((at + 1..at + 9, Num::U64));
        let body = at + 9;
        let Some(end) = usize::try_from(len).ok().and_then(|l| body.checked_add(l)) else {
            return;
        };
        if end > range.end {
            return;
        }
        let mut p = body;
        let mut push = |p: &mut usize, w: usize, kind: Num| {
            fields.push((*p..*p + w, kind));
            *p += w;
        };
        if opcode == op::CHUNK {
            // start, end, uncompressed size, crc, compression, records length, records.
            for (w, k) in [(8, Num::U64), (8, Num::U64), (8, Num::U64), (4, Num::U32)] {
                push(&mut p, w, k);
            }
            let Some(clen) = u32_at(b, p) else { return };
            push(&mut p, 4, Num::U32);
            let compression = b.get(p..p + clen).unwrap_or_default().to_vec();
            p += clen;
            push(&mut p, 8, Num::U64);
            bounds.push(p);
            if compression.is_empty() && p <= end {
                walk(b, p..end, bounds, fields);
            }
        } else {
            for f in layout(opcode) {
                if p > end {
                    break;
                }
                match f {
                    F::U8 => push(&mut p, 1, Num::U8),
                    F::U16 => push(&mut p, 2, Num::U16),
                    F::U32 => push(&mut p, 4, Num::U32),
                    F::U64 => push(&mut p, 8, Num::U64),
                    F::S | F::M | F::B => {
                        let Some(n) = u32_at(b, p) else { break };
                        push(&mut p, 4, Num::U32);
                        p += n;
                    }
                }
            }
        }
        at = end;
    }
    if at < range.end {
        bounds.push(at);
    }
}

/// A seed from MCAP bytes: every record boundary (top level, and inside uncompressed chunks),
/// every numeric field of every record header.
pub fn seed(name: &str, bytes: Vec<u8>) -> Seed {
    let mut bounds = vec![8];
    let mut fields = Vec::new();
    let end = bytes.len().saturating_sub(8);
    walk(&bytes, 8..end, &mut bounds, &mut fields);
    bounds.push(end);
    let mut cut = Vec::new();
    for &b in &bounds {
        cut.extend([b, b + 1, b + 9]);
    }
    cut.extend(bounds);
    Seed::new(name, bytes, cut, fields)
}

/// One record of a log as the rewriter sees it.
#[derive(Clone, Debug)]
pub enum Item {
    Metadata(String, BTreeMap<String, String>),
    Schema(u16, String, String, Vec<u8>),
    Channel(u16, u16, String, String, BTreeMap<String, String>),
    Message(MessageHeader, Vec<u8>),
}

/// The records of a log, in file order (chunks flattened), and its header's library string.
pub fn items(bytes: &[u8]) -> (String, Vec<Item>) {
    let mut library = String::new();
    let mut out = Vec::new();
    for rec in mcap::read::ChunkFlattener::new(bytes).expect("seed MCAP") {
        match rec.expect("seed MCAP record") {
            Record::Header(h) => library = h.library,
            Record::Metadata(m) => out.push(Item::Metadata(m.name, m.metadata)),
            Record::Schema { header, data } => out.push(Item::Schema(
                header.id,
                header.name,
                header.encoding,
                data.into_owned(),
            )),
            Record::Channel(c) => out.push(Item::Channel(
                c.id,
                c.schema_id,
                c.topic,
                c.message_encoding,
                c.metadata,
            )),
            Record::Message { header, data } => out.push(Item::Message(header, data.into_owned())),
            Record::DataEnd(_) => break,
            _ => {}
        }
    }
    (library, out)
}

/// How to write the records back.
#[derive(Clone, Copy, Debug)]
pub struct Rewrite {
    pub chunked: bool,
    pub crcs: bool,
    pub chunk_size: u64,
}

/// Write `items` as an MCAP (no compression); `None` when the writer refuses them (a mutation
/// the MCAP writer itself cannot express).
pub fn write(library: &str, items: &[Item], how: Rewrite) -> Option<Vec<u8>> {
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .use_chunks(how.chunked)
        .chunk_size(Some(how.chunk_size))
        .calculate_chunk_crcs(how.crcs)
        .calculate_data_section_crc(how.crcs)
        .calculate_summary_section_crc(how.crcs)
        .library(library)
        .create(Cursor::new(Vec::new()))
        .ok()?;
    for it in items {
        match it {
            Item::Metadata(name, md) => w
                .write_metadata(&Metadata {
                    name: name.clone(),
                    metadata: md.clone(),
                })
                .ok()?,
            Item::Schema(id, name, enc, data) => {
                w.add_schema_with_id(*id, name, enc, data).ok()?;
            }
            Item::Channel(id, schema, topic, enc, md) => {
                w.add_channel_with_id(*id, *schema, topic, enc, md).ok()?;
            }
            Item::Message(h, data) => w.write_to_known_channel(h, data).ok()?,
        }
    }
    w.finish().ok()?;
    Some(w.into_inner().into_inner())
}

/// The topic of each channel id.
pub fn topics(items: &[Item]) -> BTreeMap<u16, (String, String)> {
    items
        .iter()
        .filter_map(|it| match it {
            Item::Channel(id, _, topic, enc, _) => Some((*id, (topic.clone(), enc.clone()))),
            _ => None,
        })
        .collect()
}

/// A message's channel, as the reader would see it (for notes).
pub fn describe(items: &[Item], k: usize) -> String {
    let t = topics(items);
    match &items[k] {
        Item::Message(h, d) => format!(
            "message {k} (frame {}, {}, {} bytes)",
            h.sequence,
            t.get(&h.channel_id).map(|x| x.0.as_str()).unwrap_or("?"),
            d.len()
        ),
        other => format!("record {k} ({other:?})")
            .chars()
            .take(120)
            .collect(),
    }
}
