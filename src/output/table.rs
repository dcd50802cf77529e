//! Every text table the binary prints (the SITL report's Table 1, `sitl --compare`, the
//! campaign summary): columns sized to their widest cell, one space apart, a dashed rule under
//! the header, names left and numbers right. Cells arrive formatted: the table only lays them
//! out, so a value prints with the digits its caller chose.

use comfy_table::{CellAlignment, ContentArrangement, TableStyle};

/// Where a column's cells sit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

/// A column: its header and alignment.
pub type Column<'a> = (&'a str, Align);

/// No borders; `-` under each header; one space between columns.
const STYLE: TableStyle = TableStyle::new()
    .header_lines(comfy_table::ContentLineStyle::none().junction(' '))
    .header_separator(comfy_table::LineStyle::none().fill('-').junction(' '))
    .content_lines(comfy_table::ContentLineStyle::none().junction(' '));

/// A table being filled row by row.
pub struct TextTable {
    table: comfy_table::Table,
}

impl TextTable {
    pub fn new(columns: &[Column]) -> Self {
        let mut table = comfy_table::Table::new();
        table
            .load_style(STYLE)
            // Never wrap a cell, whatever the terminal's width.
            .set_content_arrangement(ContentArrangement::Disabled)
            .set_header(columns.iter().map(|(name, _)| *name));
        for (column, (_, align)) in table.column_iter_mut().zip(columns) {
            column.set_padding((0, 0));
            column.set_cell_alignment(match align {
                Align::Left => CellAlignment::Left,
                Align::Right => CellAlignment::Right,
            });
        }
        TextTable { table }
    }

    /// Adds a row; a row shorter than the header leaves the last cells blank.
    pub fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) -> &mut Self {
        self.table
            .add_row(cells.into_iter().map(Into::into).collect::<Vec<String>>());
        self
    }

    /// The table's lines, each ended by `\n`, each prefixed by `indent`, no trailing blanks.
    pub fn render(&self, indent: &str) -> String {
        self.table
            .lines()
            .map(|line| format!("{indent}{}\n", line.trim_end()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_fit_their_widest_cell_names_left_numbers_right() {
        let mut table = TextTable::new(&[("controller", Align::Left), ("max e", Align::Right)]);
        table.row(["dlasmc", "0.1198"]).row(["ci-dlasmc", "12.5"]);
        table.row(["pid"]);
        assert_eq!(
            table.render("  "),
            "  controller  max e\n  ---------- ------\n  dlasmc     0.1198\n  ci-dlasmc    12.5\n  pid\n"
        );
    }
}
