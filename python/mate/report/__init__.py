"""Reports: IQM and stratified-bootstrap statistics (`stats`), the committed curve files
(`curves`), Table-1 and training tables and the report folder (`tables`), figures (`figures`)."""
