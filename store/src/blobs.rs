//! Whole files in and out of the blob store, streamed: a dataset export
//! built on one host is put under its key, and any other host (sharing the
//! database and, with `RADLAB_BLOBS=s3://...`, the object store) fetches it
//! instead of building it again.

use std::path::Path;

use futures::StreamExt;
use object_store::ObjectStoreExt;
use object_store::path::Path as BlobPath;
use tokio::io::AsyncWriteExt;

use crate::{Error, Result, Store};

impl Store {
    /// Upload the file at `path` to blob `key` (multipart for large files).
    pub async fn put_file(&self, key: &str, path: &Path) -> Result<()> {
        let io = |e| Error::io(path.display().to_string(), e);
        let mut src = tokio::fs::File::open(path).await.map_err(io)?;
        let mut dst =
            object_store::buffered::BufWriter::new(self.blobs.clone(), BlobPath::from(key));
        tokio::io::copy(&mut src, &mut dst).await.map_err(io)?;
        dst.shutdown().await.map_err(io)?;
        Ok(())
    }

    /// Download blob `key` to `path` (through `<path>.partial`, renamed
    /// when complete). `false` when there is no such blob.
    pub async fn get_file(&self, key: &str, path: &Path) -> Result<bool> {
        let got = match self.blobs.get(&BlobPath::from(key)).await {
            Ok(g) => g,
            Err(object_store::Error::NotFound { .. }) => return Ok(false),
            Err(e) => return Err(e.into()),
        };
        let partial = path.with_extension("partial");
        let io = |e| Error::io(partial.display().to_string(), e);
        if let Some(parent) = path.parent() {
            tokio::fs::create_dir_all(parent)
                .await
                .map_err(|e| Error::io(parent.display().to_string(), e))?;
        }
        let mut out = tokio::fs::File::create(&partial).await.map_err(io)?;
        let mut stream = got.into_stream();
        while let Some(chunk) = stream.next().await {
            out.write_all(&chunk?).await.map_err(io)?;
        }
        out.flush().await.map_err(io)?;
        drop(out);
        tokio::fs::rename(&partial, path).await.map_err(io)?;
        Ok(true)
    }
}
