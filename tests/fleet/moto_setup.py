"""Sets up a moto S3 + IAM server for the fleet tests: a bucket and one IAM user per robot whose
policy allows reading and writing only `robots/<robot>/*` (and reading `models/*`), and a
`trainer` user that reads every robot's data and writes `models/*`. Run against a
server started with INITIAL_NO_AUTH_ACTION_COUNT equal to the calls made here (printed), so every
later request is checked against these policies. Prints the credentials as JSON.

    python moto_setup.py ENDPOINT BUCKET ROBOT...
"""

import json
import sys

import boto3

endpoint, bucket, robots = sys.argv[1], sys.argv[2], sys.argv[3:]
common = dict(endpoint_url=endpoint, region_name="us-east-1",
              aws_access_key_id="setup", aws_secret_access_key="setup")
s3 = boto3.client("s3", **common)
iam = boto3.client("iam", **common)
s3.create_bucket(Bucket=bucket)
keys = {}
for robot in robots:
    iam.create_user(UserName=robot)
    policy = {
        "Version": "2012-10-17",
        "Statement": [
            {"Effect": "Allow", "Action": ["s3:PutObject", "s3:GetObject"],
             "Resource": f"arn:aws:s3:::{bucket}/robots/{robot}/*"},
            {"Effect": "Allow", "Action": ["s3:GetObject"],
             "Resource": f"arn:aws:s3:::{bucket}/models/*"},
            # Without it AWS answers a HEAD of a missing object 403, not 404 (a HEAD carries no
            # prefix, so the grant cannot be narrowed to one; it shows key names, not objects).
            {"Effect": "Allow", "Action": ["s3:ListBucket"], "Resource": f"arn:aws:s3:::{bucket}"},
        ],
    }
    iam.put_user_policy(UserName=robot, PolicyName="own-prefix", PolicyDocument=json.dumps(policy))
    k = iam.create_access_key(UserName=robot)["AccessKey"]
    keys[robot] = {"access_key": k["AccessKeyId"], "secret_key": k["SecretAccessKey"]}
iam.create_user(UserName="trainer")
policy = {
    "Version": "2012-10-17",
    "Statement": [
        {"Effect": "Allow", "Action": ["s3:GetObject"], "Resource": f"arn:aws:s3:::{bucket}/robots/*"},
        {"Effect": "Allow", "Action": ["s3:PutObject", "s3:GetObject"],
         "Resource": f"arn:aws:s3:::{bucket}/models/*"},
        {"Effect": "Allow", "Action": ["s3:ListBucket"], "Resource": f"arn:aws:s3:::{bucket}"},
    ],
}
iam.put_user_policy(UserName="trainer", PolicyName="trainer", PolicyDocument=json.dumps(policy))
k = iam.create_access_key(UserName="trainer")["AccessKey"]
keys["trainer"] = {"access_key": k["AccessKeyId"], "secret_key": k["SecretAccessKey"]}
print(json.dumps(keys))
