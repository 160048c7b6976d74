# vis-annotate over KITTI raw on 16 GPU pods: a Kubernetes Indexed Job, one pod per shard.
#
#   kubectl apply -f docs/jobs/annotate-indexed-job.yaml
#
# Each pod gets its shard K from JOB_COMPLETION_INDEX (set by Kubernetes in Indexed mode) and the
# number of shards N from VIS_ANNOTATE_SHARD_COUNT (Kubernetes does not tell a pod the job's
# completions: keep the two equal, or pass --shard-count N). Every pod lists the whole input and
# computes the same assignment by frame count, so the pods need not talk to each other. OUT is a
# ReadWriteMany volume all pods mount; the last pod to finish writes the dataset files.
#
# A pod that fails (a sequence failed: exit status 1; killed for memory) is replaced with the same
# index, so it retries that shard's failed and pending sequences and skips those done. The new pod
# keeps the hostname <job>-<index> (and, on the same node, its boot id) in a new pid namespace, so
# it cannot see whether the old pod's process runs: it takes over the locks of its own index's
# pods, since with podReplacementPolicy: Failed Kubernetes starts it only once the old pod has
# ended (on another node, the other boot id says so). Afterwards:
#   kubectl exec ... -- vis-annotate status --output /shared/kitti_vis
apiVersion: batch/v1
kind: Job
metadata:
  name: vis-annotate
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2        # Kubernetes >= 1.29; older clusters: backoffLimit for the whole job
  podReplacementPolicy: Failed   # a replacement starts once the old pod has ended (Kubernetes >= 1.29)
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: annotate
          image: registry.example.com/vis-annotate:latest   # the repository, `make install` run in it
          command:
            - sh
            - -c
            - exec vis-annotate run --dataset kitti --input /data/KITTI_RAW --output /shared/kitti_vis --tau 0.5 --device cuda --precision fp16 --batch-size 8
          env:
            - name: VIS_ANNOTATE_SHARD_COUNT
              value: "16"
          resources:
            limits:
              nvidia.com/gpu: 1
              memory: 32Gi
          volumeMounts:
            - {name: input, mountPath: /data, readOnly: true}
            - {name: shared, mountPath: /shared}
      volumes:
        - name: input
          persistentVolumeClaim: {claimName: kitti-raw}
        - name: shared
          persistentVolumeClaim: {claimName: vis-annotate-shared}   # ReadWriteMany
