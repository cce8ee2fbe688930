# The dataset (KITTI layout under /data/kitti) and the results (/data/results), shared by every
# pod of the Job: ReadWriteMany (NFS, CephFS, EFS, Filestore...).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: usip-dataset
spec:
  accessModes:
    - ReadWriteMany
  resources:
    requests:
      storage: 100Gi
