//! PLY folders: ascii and both binary encodings, written here byte by byte.

use flashmix_host::io::read::ply;
use std::fs;
use std::path::Path;

fn binary_ply(path: &Path, big_endian: bool, pts: &[[f32; 3]], declared: usize) {
    let fmt = if big_endian {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let mut bytes = format!(
        "ply\nformat {fmt} 1.0\ncomment written by a test\nelement vertex {declared}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar intensity\nend_header\n"
    )
    .into_bytes();
    for (i, p) in pts.iter().enumerate() {
        for v in p {
            bytes.extend_from_slice(&if big_endian {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            });
        }
        bytes.push(i as u8 * 10);
    }
    fs::write(path, bytes).unwrap();
}

#[test]
fn ascii_and_binary_ply_folders() {
    let pts = [[1.0f32, 2.0, 3.0], [-4.5, 0.25, 8.0]];
    for (name, big) in [("le", false), ("be", true)] {
        let d = tempfile::tempdir().unwrap();
        binary_ply(&d.path().join("0.ply"), big, &pts, 2);
        fs::write(d.path().join("poses.txt"), "1 0 0 5 0 1 0 0 0 0 1 0\n").unwrap();
        let s: Vec<_> = ply::open(d.path())
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(s[0].scan.points, pts.to_vec(), "{name}");
        assert_eq!(s[0].scan.intensity, Some(vec![0.0, 10.0]));
        assert_eq!(s[0].pose.translation.x, 5.0);
    }
    let d = tempfile::tempdir().unwrap();
    fs::write(
        d.path().join("0.ply"),
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nend_header\n1 2 3\n4 5 -6.5\n",
    )
    .unwrap();
    fs::write(d.path().join("poses.txt"), "0 0 0 0 0 0 0 1\n").unwrap();
    let s = ply::open(d.path()).unwrap().next().unwrap().unwrap();
    assert_eq!(s.scan.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, -6.5]]);
    assert_eq!(s.scan.intensity, None);

    // A NaN vertex is dropped and counted.
    binary_ply(
        &d.path().join("0.ply"),
        false,
        &[[f32::NAN, 0.0, 0.0], [1.0, 1.0, 1.0]],
        2,
    );
    let s = ply::open(d.path()).unwrap().next().unwrap().unwrap();
    assert_eq!((s.scan.points.len(), s.scan.dropped_non_finite), (1, 1));
}

#[test]
fn truncated_and_fieldless_ply_name_the_file() {
    let d = tempfile::tempdir().unwrap();
    binary_ply(&d.path().join("0.ply"), false, &[[1.0, 2.0, 3.0]], 3);
    fs::write(d.path().join("poses.txt"), "0 0 0 0 0 0 0 1\n").unwrap();
    // The error of the folder's first (only) scan.
    let first_error = || {
        ply::open(d.path())
            .unwrap()
            .next()
            .unwrap()
            .unwrap_err()
            .to_string()
    };
    let e = first_error();
    assert!(e.contains("0.ply"), "{e}");
    fs::write(
        d.path().join("0.ply"),
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n1\n",
    )
    .unwrap();
    let e = first_error();
    assert!(e.contains("0.ply") && e.contains("'x'"), "{e}");
    // A line the header does not describe: one line naming the file, the line and what
    // it held, not the parser's nested dump.
    fs::write(
        d.path().join("0.ply"),
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 five 6\n",
    )
    .unwrap();
    let e = first_error();
    assert!(
        e.contains("0.ply")
            && e.contains("line 9")
            && e.contains("'4 five 6'")
            && !e.contains('\n'),
        "{e}"
    );
}

#[test]
fn ascii_nan_and_inf_are_read_and_dropped_like_binary_ones() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("0.ply");
    fs::write(
        &path,
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty double y\nproperty float z\nend_header\n\
         1 2 3\nnan 1 2\n4 -INF 6\n+Infinity 0 0\n7 8 9\n",
    )
    .unwrap();
    let s = ply::read_ply(&path).unwrap();
    assert_eq!(s.points, vec![[1.0, 2.0, 3.0], [7.0, 8.0, 9.0]]);
    assert_eq!(s.dropped_non_finite, 3);
    // nan in an integer property is still an error naming the file.
    fs::write(
        &path,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar intensity\nend_header\n1 2 3 nan\n",
    )
    .unwrap();
    let e = ply::read_ply(&path).unwrap_err().to_string();
    assert!(
        e.contains("0.ply") && e.contains("not a readable PLY"),
        "{e}"
    );
}
