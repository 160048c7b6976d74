"""The files a run writes: the frames, masks and flows insta-dm reads, the instance id maps,
KITTI-MOTS, YouTube-VIS, the split, and the atomic writing under them all."""

#: The version of the write stage's code (these modules and what run/sequence.py hands them), part
#: of every sequence's digest: bump it by hand when a change makes the files differ, so that
#: sequences made before are annotated again on resume.
CODE_VERSION = 1
