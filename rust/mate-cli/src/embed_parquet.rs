//! `mate-rt embed --format parquet`: the embedding table as one Apache Parquet file, with the
//! CSV's columns in the CSV's order: `episode, step, agent, variant, action` (INT64),
//! `mu_0..mu_{d-1}, logvar_0..logvar_{d-1}` and, for Mix-MATE, `mixing_weight` (FLOAT), all
//! required. Rows are collected in memory (an embedding run is episodes × steps × agents rows)
//! and written as one row group, every column zstd-compressed (the `parquet` crate's column
//! writer with its zstd codec only; no Arrow). pandas, pyarrow and polars read it as is.

use anyhow::{bail, Result};
use parquet::basic::{Compression, Repetition, Type as PhysicalType, ZstdLevel};
use parquet::column::writer::ColumnWriter;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;
use std::io::Write;
use std::sync::Arc;

/// The integer columns, in order.
pub const ID_COLUMNS: [&str; 5] = ["episode", "step", "agent", "variant", "action"];

/// The table, column by column.
pub struct Columns {
    latent: usize,
    ids: [Vec<i64>; 5],
    /// `mu_*`, then `logvar_*`, then `mixing_weight` when present.
    values: Vec<Vec<f32>>,
    mix: bool,
}

impl Columns {
    /// An empty table for latent size `latent`, with a `mixing_weight` column if `mix`.
    pub fn new(latent: usize, mix: bool) -> Columns {
        Columns { latent, ids: Default::default(), values: vec![Vec::new(); 2 * latent + usize::from(mix)], mix }
    }

    /// One row: the ids, the embedding `[μ, log σ²]` (2·latent values) and the mixing weight.
    pub fn push(&mut self, ids: [i64; 5], embedding: &[f32], mixing_weight: Option<f32>) {
        for (col, v) in self.ids.iter_mut().zip(ids) {
            col.push(v);
        }
        for (col, &v) in self.values.iter_mut().zip(embedding) {
            col.push(v);
        }
        if let (true, Some(w)) = (self.mix, mixing_weight) {
            if let Some(col) = self.values.last_mut() {
                col.push(w);
            }
        }
    }

    fn schema(&self) -> Result<Type> {
        let column = |name: &str, ty: PhysicalType| Type::primitive_type_builder(name, ty).with_repetition(Repetition::REQUIRED).build();
        let mut fields = Vec::new();
        for name in ID_COLUMNS {
            fields.push(Arc::new(column(name, PhysicalType::INT64)?));
        }
        let mut names: Vec<String> = (0..self.latent).map(|j| format!("mu_{j}")).collect();
        names.extend((0..self.latent).map(|j| format!("logvar_{j}")));
        if self.mix {
            names.push("mixing_weight".into());
        }
        for name in &names {
            fields.push(Arc::new(column(name, PhysicalType::FLOAT)?));
        }
        Ok(Type::group_type_builder("embeddings").with_fields(fields).build()?)
    }

    /// Write the table as a Parquet file into `out`.
    pub fn write<W: Write + Send>(&self, out: W) -> Result<()> {
        let rows = self.ids[0].len();
        if self.ids.iter().any(|c| c.len() != rows) || self.values.iter().any(|c| c.len() != rows) {
            bail!("embedding table columns have different lengths");
        }
        let props = Arc::new(WriterProperties::builder().set_compression(Compression::ZSTD(ZstdLevel::default())).build());
        let mut writer = SerializedFileWriter::new(out, Arc::new(self.schema()?), props)?;
        let mut group = writer.next_row_group()?;
        let mut index = 0;
        while let Some(mut column) = group.next_column()? {
            let ints = self.ids.get(index);
            let floats = index.checked_sub(ID_COLUMNS.len()).and_then(|j| self.values.get(j));
            match (column.untyped(), ints, floats) {
                (ColumnWriter::Int64ColumnWriter(w), Some(data), _) => {
                    w.write_batch(data, None, None)?;
                }
                (ColumnWriter::FloatColumnWriter(w), _, Some(data)) => {
                    w.write_batch(data, None, None)?;
                }
                _ => bail!("parquet column {index} does not fit the embedding table"),
            }
            column.close()?;
            index += 1;
        }
        group.close()?;
        writer.close()?;
        Ok(())
    }
}
