//! Reading stored files back, refusing any that changed since ingest.
//! A file may be a slice of an MCAP bag ([`crate::bag`]): reading it seeks
//! into the bag.

use object_store::ObjectStoreExt;
use object_store::path::Path as BlobPath;

use crate::sequences::FileRow;
use crate::{Error, Result, Store};

/// BLAKE3 of `bytes`, lower-case hex.
pub fn hash_hex(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex().to_string()
}

/// The blob key of content with hash `blake3_hex` (content-addressed, so a
/// repeated or abandoned copy never corrupts anything).
pub fn blob_key(blake3_hex: &str) -> String {
    format!("sha/{}/{}", &blake3_hex[..2], blake3_hex)
}

impl Store {
    /// The bytes of a stored file, after checking its size and hash.
    ///
    /// Every failure names the file by its path relative to the sequence
    /// root (`radar/<t>.png of sequence 3`), never by its server location:
    /// a file deleted in place or a blob gone is [`Error::FileMissing`], a
    /// file changed, unreadable or no longer a regular file is
    /// [`Error::FileChanged`].
    pub async fn read_file(&self, file: &FileRow) -> Result<Vec<u8>> {
        let bytes = self
            .read_file_unchecked(file)
            .await
            .map_err(|e| name_relative(file, e))?;
        verify(file, &bytes).map_err(|e| name_relative(file, e))?;
        Ok(bytes)
    }

    async fn read_file_unchecked(&self, file: &FileRow) -> Result<Vec<u8>> {
        Ok(match file.storage.as_str() {
            "blob" => {
                let got = self
                    .blobs
                    .get(&BlobPath::from(file.location.as_str()))
                    .await?;
                got.bytes().await?.to_vec()
            }
            _ => {
                // A message inside an MCAP bag: seek into the bag.
                let slice = crate::bag::get_slice(&self.pool, file.id).await?;
                let path = file.location.clone();
                tokio::task::spawn_blocking(move || match slice {
                    Some(s) => crate::bag::read_slice_blocking(&s),
                    None => std::fs::read(&path).map_err(|e| Error::io(path, e)),
                })
                .await
                .map_err(|e| Error::Conflict(format!("file reader task failed: {e}")))??
            }
        })
    }

    /// Copy `bytes` into the blob store under their content hash unless a
    /// blob of that hash exists; returns the key and whether this call
    /// created it (so a failed ingest removes only what it added).
    pub async fn put_blob_new(&self, blake3_hex: &str, bytes: Vec<u8>) -> Result<(String, bool)> {
        let key = blob_key(blake3_hex);
        match self.blobs.head(&BlobPath::from(key.as_str())).await {
            Ok(_) => return Ok((key, false)),
            Err(object_store::Error::NotFound { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        Ok((self.put_blob(blake3_hex, bytes).await?, true))
    }

    /// Delete the blobs `keys` that no stored file refers to (the blobs of
    /// an ingest that failed); returns how many were deleted.
    pub async fn delete_unreferenced_blobs(&self, keys: &[String]) -> Result<usize> {
        let mut deleted = 0;
        for key in keys {
            let used: Option<i64> = sqlx::query_scalar(
                "SELECT id FROM files WHERE storage = 'blob' AND location = $1 LIMIT 1",
            )
            .bind(key)
            .fetch_optional(&self.pool)
            .await?;
            if used.is_some() {
                continue;
            }
            match self.blobs.delete(&BlobPath::from(key.as_str())).await {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => deleted += 1,
                Err(e) => return Err(e.into()),
            }
        }
        Ok(deleted)
    }

    /// Copy `bytes` into the blob store under their content hash.
    pub async fn put_blob(&self, blake3_hex: &str, bytes: Vec<u8>) -> Result<String> {
        let key = blob_key(blake3_hex);
        self.blobs
            .put(&BlobPath::from(key.as_str()), bytes.into())
            .await?;
        Ok(key)
    }
}

/// `file`'s name for a client: its path relative to the sequence root.
pub fn client_name(file: &FileRow) -> String {
    format!("{} of sequence {}", file.rel_path, file.sequence_id)
}

/// Re-express a read error of `file` by the file's relative name, with no
/// server path in it; other errors pass unchanged.
fn name_relative(file: &FileRow, e: Error) -> Error {
    use std::io::ErrorKind;
    let path = client_name(file);
    match e {
        Error::FileChanged { detail, .. } => Error::FileChanged { path, detail },
        Error::Io { source, .. } => match source.kind() {
            ErrorKind::NotFound => Error::FileMissing {
                path,
                detail: "the source file was deleted or moved".into(),
            },
            kind => Error::FileChanged {
                path,
                detail: format!("the source file can no longer be read ({kind})"),
            },
        },
        Error::Blob(object_store::Error::NotFound { .. }) => Error::FileMissing {
            path,
            detail: "its copy in the blob store was deleted".into(),
        },
        other => other,
    }
}

/// Check `bytes` against the size and hash recorded at ingest.
pub fn verify(file: &FileRow, bytes: &[u8]) -> Result<()> {
    if bytes.len() as i64 != file.size_bytes {
        return Err(Error::FileChanged {
            path: file.location.clone(),
            detail: format!(
                "size is {} bytes, was {} at ingest",
                bytes.len(),
                file.size_bytes
            ),
        });
    }
    let h = hash_hex(bytes);
    if h != file.blake3 {
        return Err(Error::FileChanged {
            path: file.location.clone(),
            detail: "content hash differs from the one recorded at ingest".into(),
        });
    }
    Ok(())
}
